"""Generated code of proto package `mocap.shard.v1` (.ci/gen_proto.sh); do not edit."""
