"""Generated protobuf code of the `mocap.common` API.

Sources in proto/; regenerate with .ci/gen_proto.sh.
"""
