"""Generated protobuf code of the `mocap.query` API (sources in proto/, regenerate with .ci/gen_proto.sh)."""
