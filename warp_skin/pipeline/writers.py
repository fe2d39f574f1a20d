"""The one table of frame writers: an output's suffix -> how a run writes its frames.

Every path that writes frames (``write_frames`` in process, a chunk's ``render_chunk`` in process or on
a Dask worker, the CLI's output check) takes its writer from :data:`WRITERS` through :func:`writer_for`:

- files a frame: OBJ, PLY and Houdini geometry (``save_mesh``), and ``.npz`` point caches (``points``,
  ``normals`` where the frames have them, ``frame``; float32, uncompressed);
- one file a sequence: USD point caches (``write_usd``; chunked runs write a value-clip layer a chunk
  and a stage that joins them) and Alembic caches (``write_alembic``, written in order: not chunked).

A writer's :meth:`Writer.prepare` makes what its frames share before any is written (the OBJ writer's
compiled record formatters, loaded on the calling thread): the table owns its encoders.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..atomic import atomic_write
from ..errors import UsageError, require
from ..formats import ALEMBIC_SUFFIXES, HOUDINI_SUFFIXES, USD_SUFFIXES, suffix_of
from .overlap import MAX_FRAMES_IN_FLIGHT

if TYPE_CHECKING:
    from ..io.mesh import ObjRecords

__all__ = ["WRITERS", "FrameOptions", "Writer", "output_suffixes", "save_frame", "writer_for"]


@dataclass(frozen=True)
class FrameOptions:
    """What the frames of one output share: ``colors`` (shape [point_count, 3], PLY vertex colours),
    ``capture_form`` (a Houdini output's, see :func:`warp_skin.save_mesh`), ``obj_records`` (the OBJ
    writer's compiled formatters, :class:`warp_skin.io.mesh.ObjRecords`, or None)."""

    colors: np.ndarray | None = None
    capture_form: str | None = None
    obj_records: ObjRecords | None = None


@dataclass(frozen=True)
class Writer:
    """How one kind of output is written.

    Attributes:
        name: the kind, as messages name it (``"OBJ"``, ``"USD point cache"``).
        sequence: one file holds every frame (no frame token needed).
        chunked: chunked runs may write it (per-frame files; USD as value clips); Alembic is written in
            order, by one process.
        extra: (module, extra, what) the writer needs, checked before any frame is deformed; or None.
        write_frame: ``(target, mesh, frame, options)``: one frame's file (per-frame writers).
        write_sequence: ``(output, mesh, samples, fps, frame_numbers)``: the whole sequence from
            ``(frame, points, {"normals", "velocities"})`` samples (sequence writers).
        value_clips: chunked runs write it as a value-clip layer a chunk and a stage joining them (USD).
        records: ``(mesh) -> ObjRecords or None``: the compiled record formatters its frames share (OBJ).
    """

    name: str
    sequence: bool = False
    chunked: bool = True
    extra: tuple[str, str, str] | None = None
    write_frame: Callable | None = None
    write_sequence: Callable | None = None
    value_clips: bool = False
    records: Callable | None = None

    @property
    def frames_held(self) -> int | None:
        """The frames ``write_frames`` keeps unreleased at most while the next are computed (a frame a
        file: those waiting for or on a writer thread), for ``animate_frames(reuse_buffers=...)``; None
        for a sequence writer, which does not release its frames."""
        return None if self.sequence else MAX_FRAMES_IN_FLIGHT

    def check(self) -> None:
        """Refuse the output now (naming the extra) if its writer's package is missing."""
        if self.extra is not None:
            require(*self.extra)

    def prepare(self, mesh, *, colors=None, capture_form: str | None = None) -> FrameOptions:
        """What this output's frames share, made here, on the thread that calls (before writer threads
        start: the OBJ formatters' kernels are loaded and run once on it)."""
        records = None if self.records is None else self.records(mesh)
        return FrameOptions(colors=colors, capture_form=capture_form, obj_records=records)


def save_frame(target, mesh, frame, options: FrameOptions = FrameOptions()) -> None:
    """One frame's mesh file (OBJ, PLY, Houdini): points, normals, velocities and, for Houdini files, the
    attributes the deformation changed; ``options.capture_form`` rewrites a Houdini file's capture."""
    from ..io.mesh import save_mesh

    houdini_only = {}
    if options.capture_form is not None:
        houdini_only["capture_form"] = options.capture_form
    if frame.attributes:
        houdini_only["houdini_attributes"] = frame.attributes
    save_mesh(
        target, mesh, frame.points, normals=frame.normals, colors=options.colors, velocities=frame.velocities,
        obj_records=options.obj_records, **houdini_only,
    )  # fmt: skip


def save_points(target, mesh, frame, options: FrameOptions = FrameOptions()) -> None:
    """One frame as ``.npz``: ``points`` (and ``normals``), float32, uncompressed, and ``frame``, atomically."""
    arrays = {"points": np.asarray(frame.points, dtype=np.float32), "frame": np.float64(frame.frame)}
    if frame.normals is not None:
        arrays["normals"] = np.asarray(frame.normals, dtype=np.float32)
    with atomic_write(target, "wb") as stream:
        np.savez(stream, **arrays)


def _obj_records(mesh):
    """The OBJ formatters in compiled code for a mesh past their threshold (the same bytes as Python's)."""
    from ..io.mesh import FAST_RECORDS_FROM

    if mesh.point_count < FAST_RECORDS_FROM:
        return None
    from .obj_text import prepare

    return prepare()


def _write_usd(output, mesh, samples: Iterable, fps: float, frame_numbers) -> None:
    from ..io.usd import write_usd

    write_usd(output, mesh, samples, fps=fps)


def _write_alembic(output, mesh, samples: Iterable, fps: float, frame_numbers) -> None:
    from ..io.alembic import write_alembic

    write_alembic(output, mesh, samples, fps=fps, frame_numbers=frame_numbers)


_HOUDINI = Writer("Houdini geometry", write_frame=save_frame)
_USD = Writer(
    "USD point cache", sequence=True, extra=("pxr", "usd", "USD output"), write_sequence=_write_usd, value_clips=True
)

WRITERS: dict[str, Writer] = {
    ".obj": Writer("OBJ", write_frame=save_frame, records=_obj_records),
    ".ply": Writer("PLY", write_frame=save_frame),
    **dict.fromkeys(HOUDINI_SUFFIXES, _HOUDINI),
    **dict.fromkeys(USD_SUFFIXES, _USD),
    **dict.fromkeys(
        ALEMBIC_SUFFIXES,
        Writer(
            "Alembic cache",
            sequence=True,
            chunked=False,
            extra=("alembic3d", "alembic", "Alembic output"),
            write_sequence=_write_alembic,
        ),
    ),
    ".npz": Writer("point cache", write_frame=save_points),
}
"""Every output a run writes, by suffix (compound suffixes such as ``.bgeo.sc`` matched whole)."""


def output_suffixes() -> str:
    """The outputs a run writes, for messages: ``.obj, .ply, .geo, ..., .abc or .npz``."""
    names = list(WRITERS)
    return ", ".join(names[:-1]) + " or " + names[-1]


def writer_for(output) -> Writer:
    """The writer of ``output`` (a path or pattern) by its suffix; a UsageError naming the suffixes otherwise."""
    suffix = suffix_of(Path(output), WRITERS)
    if suffix is None:
        raise UsageError(f"{output}: the output must end in {output_suffixes()}")
    return WRITERS[suffix]
