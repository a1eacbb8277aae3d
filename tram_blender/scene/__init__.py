"""Scene building from a result file: camera, armatures, actions, mesh, ground."""
