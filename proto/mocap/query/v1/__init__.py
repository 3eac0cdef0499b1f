"""Generated code of proto package `mocap.query.v1` (.ci/gen_proto.sh); do not edit."""
