#!/usr/bin/env bash
# Regenerates the Python code of proto/ beside the sources (import path = proto package,
# e.g. mocap.shard.v1.shard_pb2), with .pyi stubs from mypy-protobuf.
#   .ci/gen_proto.sh          regenerate in place
#   .ci/gen_proto.sh --check  regenerate into a temporary folder; fail if anything differs
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-.venv/bin/python}"
[ -x "$PY" ] || PY=$(command -v python3)
case "$PY" in /*) ;; *) PY="$PWD/$PY" ;; esac
# protoc finds its mypy plugins (protoc-gen-mypy, protoc-gen-mypy_grpc) on PATH
export PATH="$(dirname "$PY"):$PATH"

gen() {  # gen OUT_DIR
    local out="$1"
    local protos
    protos=$(cd proto && find mocap -name '*.proto' | LC_ALL=C sort)
    (cd proto && "$PY" -m grpc_tools.protoc -I . \
        --python_out="$out" --grpc_python_out="$out" --mypy_out="$out" --mypy_grpc_out="$out" \
        $protos) 2> >(grep -v "^Writing mypy to" >&2)
}

if [ "${1:-}" = "--check" ]; then
    tmp=$(mktemp -d)
    trap 'rm -rf "$tmp"' EXIT
    gen "$tmp"
    status=0
    while IFS= read -r f; do
        if ! cmp -s "$tmp/$f" "proto/$f"; then
            echo "gen_proto: proto/$f is out of date; run .ci/gen_proto.sh" >&2
            status=1
        fi
    done < <(cd "$tmp" && find . -type f \( -name '*_pb2*.py' -o -name '*_pb2*.pyi' \) | sed 's|^\./||' | LC_ALL=C sort)
    # generated files whose .proto is gone
    while IFS= read -r f; do
        if [ ! -e "$tmp/$f" ]; then
            echo "gen_proto: proto/$f has no source any more; delete it" >&2
            status=1
        fi
    done < <(cd proto && find . -type f \( -name '*_pb2*.py' -o -name '*_pb2*.pyi' \) | sed 's|^\./||' | LC_ALL=C sort)
    exit $status
fi
gen "$PWD/proto"
