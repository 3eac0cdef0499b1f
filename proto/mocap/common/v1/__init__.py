"""Generated code of proto package `mocap.common.v1` (.ci/gen_proto.sh); do not edit."""
