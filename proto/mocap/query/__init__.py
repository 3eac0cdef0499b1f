"""Generated protobuf code of the `mocap.query` API.

Sources in proto/; regenerate with .ci/gen_proto.sh.
"""
