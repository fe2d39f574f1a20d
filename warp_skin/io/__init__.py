"""Files: capture and pose files, meshes (one format registry), Houdini geometry, glTF, USD; no kernels."""
