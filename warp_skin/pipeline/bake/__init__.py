"""UsdSkel stages baked to point caches (:mod:`.usdskel`), their samples written in one layer or as value
clips by worker processes (:mod:`.clips`)."""

from .clips import CHUNK_BYTES, MAX_CLIP_WRITERS, ClipWriters, clip_folder, write_clip
from .usdskel import BakeReport, bake_usd

__all__ = ["CHUNK_BYTES", "MAX_CLIP_WRITERS", "BakeReport", "ClipWriters", "bake_usd", "clip_folder", "write_clip"]
