"""Writers from the data model to interchange formats (BVH, glTF) for retargeted or curated motion."""
