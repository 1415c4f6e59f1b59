"""The pybullet world: the scene and its config, meshes, ground, collisions,
and ``vantage world`` (contact sheets, layout info)."""
