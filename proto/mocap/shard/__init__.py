"""Generated protobuf code of the `mocap.shard` API.

Sources in proto/; regenerate with .ci/gen_proto.sh.
"""
