"""Skinned characters out: a source's skins, their capture and their animation as joints, weights and
animation a reader deforms itself (UsdSkel, glTF), rather than a baked cache."""
