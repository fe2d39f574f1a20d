"""File formats by suffix, in one place: the suffixes every module checks, and how a file's format is found
(compound suffixes such as ``.bgeo.sc`` and ``.geo.gz`` matched whole, case-insensitively)."""

from pathlib import Path

__all__ = [
    "ALEMBIC_SUFFIXES",
    "CACHE_SUFFIXES",
    "CAPTURE_SUFFIXES",
    "GLTF_SUFFIXES",
    "HOUDINI_SUFFIXES",
    "MESH_SUFFIXES",
    "USD_SUFFIXES",
    "has_suffix",
    "is_houdini_path",
    "suffix_of",
]

CAPTURE_SUFFIXES = (".json", ".npz")
"""Capture and pose files."""
GLTF_SUFFIXES = (".glb", ".gltf")
USD_SUFFIXES = (".usd", ".usda", ".usdc")
ALEMBIC_SUFFIXES = (".abc",)
"""Alembic point caches (Ogawa), written only: one file a sequence, as a USD cache."""
CACHE_SUFFIXES = USD_SUFFIXES + ALEMBIC_SUFFIXES
"""Outputs that hold a whole sequence in one file (no frame token needed)."""
HOUDINI_SUFFIXES = (".geo", ".bgeo", ".bgeo.sc", ".geo.gz", ".bgeo.gz", ".geo.sc")
"""Houdini geometry: ASCII or binary JSON, plain, gzip'd or in a blosc container."""
MESH_SUFFIXES = (".obj", ".ply", *HOUDINI_SUFFIXES)
"""Every mesh format ``load_mesh`` and ``save_mesh`` take."""


def suffix_of(path, known) -> str | None:
    """The longest of ``known`` that ``path``'s name ends with (``.bgeo.sc`` before ``.sc``), or None."""
    name = Path(path).name.lower()
    matches = [suffix for suffix in known if name.endswith(suffix)]
    return max(matches, key=len) if matches else None


def has_suffix(path, known) -> bool:
    """Whether ``path``'s name ends with one of ``known``."""
    return suffix_of(path, known) is not None


def is_houdini_path(path) -> bool:
    """Whether a file name ends in one of Houdini's geometry suffixes."""
    return has_suffix(path, HOUDINI_SUFFIXES)
