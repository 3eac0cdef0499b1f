"""Generated protobuf code of the `mocap` API.

Sources in proto/; regenerate with .ci/gen_proto.sh.
"""
