"""Generated protobuf code of the `mocap.shard` API (sources in proto/, regenerate with .ci/gen_proto.sh)."""
