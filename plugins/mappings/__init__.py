"""Built-in BVH name mappings (``bvh_<name>.toml``), package data read by `plugins._bvh_mapping`."""
