"""Generated protobuf code of the `mocap.common` API (sources in proto/, regenerate with .ci/gen_proto.sh)."""
