"""Generated protobuf code of the `mocap` API (sources in proto/, regenerate with .ci/gen_proto.sh)."""
