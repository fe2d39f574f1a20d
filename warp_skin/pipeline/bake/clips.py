"""A bake's value-clip layers (``bake_usd(clip_writers=N)``), written by N worker processes.

The animated point prims' samples are written as value-clip layers side by side rather than one after
another in the baking process (usd-core's ``Set`` and ``Save`` hold Python's GIL: threads would take
turns). The baking process computes each frame into one of a few staging arrays, which threads copy into
a chunk's file (in ``/dev/shm`` where it has room for the chunks alive at once, else in the temporary
folder), and hands the full chunk to a writer process, which reads it into usd-core's arrays and saves
the chunk's clip layer. Beside ``wave.usdc``:

- ``wave.clips/wave.<first>-<last>.usdc``: a chunk's samples of every clipped prim's ``points``,
  ``normals`` (where baked) and ``extent``, and the next chunk's first sample (so that a reader between
  two clips interpolates as in one layer);
- ``wave.clips/wave.manifest.usda``: the attributes the clips hold;
- ``wave.clips/wave.rest.usdc``: those attributes' default values (the prims' own), a sublayer of the
  output weaker than the clips, so that the stage's defaults are BakeSkinning's (a default in the
  output's own layer would hide the clips' samples).

The writers are forked where this process has one thread (Linux), else started by Python's fork server
(or spawned where there is none), as a forked child of a threaded process can deadlock. The fork server
is asked to preload usd-core and this module (:data:`FORK_SERVER_PRELOAD`, through
``multiprocessing.set_forkserver_preload``, which replaces a list set before; a server already running
keeps its own), so that a writer starts in milliseconds rather than importing them. A writer is started
without the baking process's main module (:func:`_main_left_out`): Python's fork-server and spawned
children otherwise run the main script again before their first job (its imports: Warp's, about a
second a writer on a 16-core host; a bake outside a main guard, again), and the writers' jobs name only
this module's functions. The clips go to a temporary folder renamed into place at the end, so a failed
bake leaves an older output and its clips as they were.
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import os
import shutil
import sys
import tempfile
import types
from concurrent.futures import Future, ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import FileFormatError, UsageError
from ...io.usd import vt_points

__all__ = [
    "CHUNK_BYTES",
    "FRAME_COPIERS",
    "STAGING_BYTES",
    "FORK_SERVER_PRELOAD",
    "MAX_CLIP_WRITERS",
    "ClipJob",
    "ClipPrim",
    "ClipWriters",
    "clip_folder",
    "write_clip",
]

CHUNK_BYTES = 128 << 20
"""A chunk's samples at most (its file), unless one frame is larger. Each chunk's layer also holds
the next chunk's first frame, so larger chunks write fewer repeated frames; at most a chunk a writer,
the two being filled and one being closed are in memory at once."""

MAX_CLIP_WRITERS = 256
"""Writer processes a bake may start, at most."""


@dataclass(frozen=True)
class ClipPrim:
    """A clipped prim: its path and the rows of each frame it takes in a chunk's buffer (its points, then
    its normals when ``normal_count``)."""

    path: str
    point_count: int
    normal_count: int
    offset: int


@dataclass(frozen=True)
class ClipJob:
    """A chunk for a writer: the layer to write, the chunk's file ([frames, rows, 3] float32), what its rows
    are, and the times: its frames', then (with ``next_buffer``) the next chunk's first, row 0 of that
    chunk's file."""

    layer: str
    label: str
    buffer: str
    rows: int
    times: tuple[float, ...]
    prims: tuple[ClipPrim, ...]
    next_buffer: str | None = None


def clip_folder(output: Path) -> Path:
    """The folder of an output's clip layers: ``wave.clips`` beside ``wave.usdc``."""
    return output.parent / f"{output.stem}.clips"


def write_clip(job: ClipJob) -> str:
    """Write one chunk's clip layer (run in a writer process); returns its path.

    Raises:
        FileFormatError: the layer could not be written (named as it will be in the output's folder).
    """
    try:
        return _write_clip(job)
    except (OSError, RuntimeError) as error:  # usd-core's errors are RuntimeErrors
        raise FileFormatError(f"{job.label}: cannot write the clip layer ({str(error).strip()})") from None


def _write_clip(job: ClipJob) -> str:
    from pxr import Sdf, Usd, UsdGeom

    layer = Sdf.Layer.CreateAnonymous(".usdc")
    stage = Usd.Stage.Open(layer)
    attributes = []  # made before the change block: a stage does not recompose inside one
    for prim in job.prims:
        geometry = UsdGeom.PointBased(stage.OverridePrim(prim.path))
        normals = geometry.CreateNormalsAttr() if prim.normal_count else None
        attributes.append((prim, geometry.CreatePointsAttr(), geometry.CreateExtentAttr(), normals))
    own = len(job.times) - (job.next_buffer is not None)
    with contextlib.ExitStack() as files, Sdf.ChangeBlock():
        chunk = files.enter_context(open(job.buffer, "rb", buffering=0))
        following = None if job.next_buffer is None else files.enter_context(open(job.next_buffer, "rb", buffering=0))
        for prim, points, extent, normals in attributes:
            for row, time in enumerate(job.times):
                source, name, at = (chunk, job.buffer, row) if row < own else (following, job.next_buffer, 0)
                at = (at * job.rows + prim.offset) * 12
                values = _read_points(source, at, prim.point_count, name)
                points.Set(values, time)
                extent.Set(UsdGeom.PointBased.ComputeExtent(values), time)
                if normals is not None:
                    normals.Set(_read_points(source, at + 12 * prim.point_count, prim.normal_count, name), time)
    layer.Export(job.layer)
    return job.layer


def _read_points(chunk, offset: int, count: int, name: str):
    """A new Vt.Vec3fArray of ``count`` points read from the open file ``chunk`` at byte ``offset``,
    straight into the array's storage."""
    values, view = vt_points(count)
    target = memoryview(view).cast("B")
    chunk.seek(offset)
    while target:
        read = chunk.readinto(target)
        if not read:
            raise OSError(f"{name}: the chunk ends {len(target)} bytes short")
        target = target[read:]
    return values


def _prepare_writer() -> None:
    """A writer's start: usd-core imported and its first use made (the schema registry, the crate format)
    before the first chunk comes; an interrupt (Ctrl-C reaches the whole process group) left to the baking
    process, which stops the writers and removes their layers."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from pxr import Sdf, Usd, UsdGeom

    stage = Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usdc"))
    UsdGeom.PointBased(stage.OverridePrim("/Warm")).CreatePointsAttr().Set(vt_points(1)[0], 1.0)


def _single_threaded() -> bool:
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


FORK_SERVER_PRELOAD = ("pxr.Sdf", "pxr.Usd", "pxr.UsdGeom", "pxr.Vt", __name__)
"""What the fork server imports as it starts, so that each writer forked from it starts with usd-core
and this module loaded rather than importing them itself. (Python's default, ``__main__``, is left out:
the writers are started without it, :func:`_main_left_out`.)"""


@contextlib.contextmanager
def _main_left_out():
    """Within the block, processes started by Python's fork server or spawned do not load the main module:
    ``sys.modules["__main__"]`` is a module with no file or spec, so ``multiprocessing`` prepares none
    (it would run the main script again in each child, as ``__mp_main__``, before the child's first job).
    Used around each submission to a pool of such writers (a submission may start one), in the baking
    process's thread; a forked writer prepares nothing and keeps the main module as it is."""
    main = sys.modules.get("__main__")
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        if main is None:
            del sys.modules["__main__"]
        else:
            sys.modules["__main__"] = main


def _context():
    if sys.platform.startswith("linux") and _single_threaded():
        return multiprocessing.get_context("fork")
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    # The process's one fork server takes the list when it starts (a server already running keeps its own).
    context.set_forkserver_preload(list(FORK_SERVER_PRELOAD))
    return context


def _writers_lost() -> UsageError:
    return UsageError("clip_writers: a writer process ended abruptly (killed, or out of memory)")


SHARED_MEMORY = Path("/dev/shm")
"""Where the chunks go when it has room for them (a memory file system); else the system's temporary folder."""


def _scratch_folder(needed: int) -> Path:
    """A new folder for chunks taking up to ``needed`` bytes: in :data:`SHARED_MEMORY` where it is a folder
    with that much free (a container's is often 64 MB), else in the system's temporary folder (on disk:
    slower, but it holds them)."""
    try:
        status = os.statvfs(SHARED_MEMORY)
        free = status.f_bavail * status.f_frsize
    except (OSError, AttributeError):  # no such folder, or no statvfs (Windows)
        free = 0
    return Path(tempfile.mkdtemp(prefix="warp_skin_clips_", dir=SHARED_MEMORY if free >= needed else None))


def _remove(path: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def _write_rows(handle: int, rows: np.ndarray, offset: int) -> None:
    """``rows`` (float32, contiguous) into the open file ``handle`` at byte ``offset``."""
    data = memoryview(rows).cast("B")
    if hasattr(os, "pwrite"):  # positioned: several threads write one file at once
        while data:
            written = os.pwrite(handle, data, offset)
            data, offset = data[written:], offset + written
        return
    os.lseek(handle, offset, os.SEEK_SET)  # one copying thread where there is no pwrite (Windows)
    while data:
        data = data[os.write(handle, data) :]


FRAME_COPIERS = 3
"""Threads copying the baking process's frames into the chunk files (``os.pwrite``, which holds no GIL)
while the next frames are computed, at most; the baking process holds one frame more than that in memory
(its staging arrays), within :data:`STAGING_BYTES`."""

STAGING_BYTES = 256 << 20
"""The staging arrays' bytes at most, unless two frames are larger (two are always held)."""


class _Chunk:
    """A chunk of ``frames`` frames: its file of [frames, rows, 3] float32, open for the copies into it, the
    copies its layer waits for (its own, and the next chunk's first frame, which its layer also holds so
    that a clip interpolates up to the next clip's first sample as one layer would) and the times given."""

    def __init__(self, path: Path, frames: int):
        self.path, self.frames = path, frames
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)
        self.handle: int | None = os.open(path, flags, 0o600)
        self.copies: list[Future] = []
        self.times: list[float] = []

    def close(self) -> None:
        if self.handle is not None:
            os.close(self.handle)
            self.handle = None


class ClipWriters:
    """``count`` writer processes and the chunks they write, for one output (a context manager).

    Made before the bake reads its stage, so that the writers fork from a process with one thread. Then
    :meth:`start` names the clipped prims; :meth:`frame` gives the rows a frame is computed into and
    :meth:`frame_done` says it is (the frame is then copied into its chunk's file on a copying thread);
    :meth:`hand_over` gives the last chunks to the writers; :meth:`author` writes the manifest and the
    rest layer and authors the clips on the output's stage; :meth:`finish` waits for every layer;
    :meth:`commit` moves the clips into place. Leaving the block without :meth:`commit` removes
    everything written.
    """

    def __init__(self, output: Path, count: int):
        self.output = Path(output)
        context = _context()
        self._forked = context.get_start_method() == "fork"  # a forked writer prepares nothing: main as it is
        self._pool = ProcessPoolExecutor(max_workers=count, mp_context=context, initializer=_prepare_writer)
        for _ in range(count):  # every writer starts now and imports usd-core while the bake reads its stage
            self._submit_job(int)
        self._count = count
        self._scratch: Path | None = None  # the chunks' folder, made by start()
        self._folder = Path(tempfile.mkdtemp(prefix=f".{self.output.stem}.clips.", dir=self.output.parent))
        self._committed = False
        self._pending: list[tuple[Future, Path]] = []
        self._layers: list[tuple[str, float, float]] = []  # (asset name, first time, last time written)
        self._prims: tuple[ClipPrim, ...] = ()
        self._rows = 0
        self._frames_a_chunk = 1
        self._frames_unassigned = 0  # frames to come that no chunk made has room for
        self._filling: _Chunk | None = None
        self._full: _Chunk | None = None
        self._closing: collections.deque[tuple[_Chunk, _Chunk | None]] = collections.deque()  # (chunk, the next)
        self._open: list[_Chunk] = []  # chunks whose files are open
        self._made = 0  # chunks made, for their files' names
        # Frames are copied into the chunk files, and written chunk files removed, on these threads (no
        # Warp, no usd-core); each frame is computed into one of the staging arrays while others are copied.
        self._copiers = FRAME_COPIERS if hasattr(os, "pwrite") else 1
        self._copier = ThreadPoolExecutor(max_workers=self._copiers, thread_name_prefix="warp_skin_clip_frames")
        self._staging: list[np.ndarray] = []
        self._pinned: list = []  # the page-locked Warp arrays the staging arrays view, where pinned
        self._staging_copies: list[list[Future]] = []  # each staging array's copies in flight
        self._given = 0  # frames given by frame()

    def __enter__(self) -> ClipWriters:
        return self

    def __exit__(self, *error) -> None:
        for future, _ in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._copier.shutdown(wait=True, cancel_futures=True)
        for chunk in self._open:
            chunk.close()
        self._filling = self._full = None
        self._closing.clear()
        self._open.clear()
        self._staging, self._pinned = [], []
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
        if not self._committed:
            shutil.rmtree(self._folder, ignore_errors=True)

    def start(self, prims: list[tuple[str, int, int]], frame_count: int, *, pinned: bool = False) -> None:
        """The clipped prims as (path, point count, normal count), and the number of frames to come;
        ``pinned``: the staging arrays in page-locked memory (frames computed on a GPU are copied into it
        by DMA)."""
        offset, laid_out = 0, []
        for path, points, normals in prims:
            laid_out.append(ClipPrim(path, points, normals, offset))
            offset += points + normals
        self._prims, self._rows = tuple(laid_out), offset
        by_size = max(1, CHUNK_BYTES // max(1, 12 * offset))
        by_writers = -(-frame_count // self._count)  # a chunk a writer, where chunks that size fit
        self._frames_a_chunk = max(1, min(by_size, by_writers))
        self._frames_unassigned = frame_count
        # At most a chunk a writer, the two being filled and one whose copies end are alive at once.
        self._scratch = _scratch_folder((self._count + 3) * 4 * self._frames_a_chunk * self._rows * 3)
        staged = max(2, min(self._copiers + 1, STAGING_BYTES // max(1, 12 * self._rows)))
        if pinned:
            from ... import _runtime

            wp = _runtime.init_warp()
            shape = self._rows * 3
            self._pinned = [wp.empty(shape, dtype=wp.float32, device="cpu", pinned=True) for _ in range(staged)]
            self._staging = [array.numpy().reshape(self._rows, 3) for array in self._pinned]
        else:
            self._staging = [np.empty((self._rows, 3), dtype=np.float32) for _ in range(staged)]
        self._staging_copies = [[] for _ in self._staging]

    @property
    def prims(self) -> tuple[ClipPrim, ...]:
        """The clipped prims, in :meth:`start`'s order."""
        return self._prims

    def frame(self, time: float) -> np.ndarray:
        """shape [rows, 3] float32: the rows to compute the frame at ``time`` into (each prim's rows from its
        :attr:`ClipPrim.offset`), until :meth:`frame_done`. Times come in increasing order."""
        if self._filling is None:
            frames = min(self._frames_a_chunk, self._frames_unassigned)
            if frames <= 0:
                raise UsageError("ClipWriters.frame: more frames than start() was told of")
            self._frames_unassigned -= frames
            self._made += 1
            self._filling = _Chunk(self._scratch / f"chunk{self._made}.f32", frames)
            self._open.append(self._filling)
        self._filling.times.append(float(time))
        staging = self._given % len(self._staging)
        self._given += 1
        for copy in self._staging_copies[staging]:  # the array's last frame copied out
            self._copied(copy)
        self._staging_copies[staging] = []
        return self._staging[staging]

    def frame_done(self) -> None:
        """The frame last given by :meth:`frame` is computed: it is copied into its chunk; the full chunk
        before it, if any, goes to a writer once that copy and its own end (its layer reads this frame from
        this chunk's file); its own chunk, once full, waits for the next frame."""
        chunk = self._filling
        staging = (self._given - 1) % len(self._staging)
        copy = self._copy(self._staging[staging], chunk, len(chunk.times) - 1)
        self._staging_copies[staging].append(copy)
        if self._full is not None:
            self._full.copies.append(copy)
            self._closing.append((self._full, chunk))
            self._full = None
        if len(chunk.times) == chunk.frames:
            self._full, self._filling = chunk, None
        while self._closing and all(copy.done() for copy in self._closing[0][0].copies):
            self._submit(*self._closing.popleft())

    def _copy(self, rows: np.ndarray, chunk: _Chunk, slot: int) -> Future:
        copy = self._copier.submit(_write_rows, chunk.handle, rows, slot * self._rows * 12)
        chunk.copies.append(copy)
        return copy

    def _copied(self, copy: Future) -> None:
        try:
            copy.result()
        except OSError as error:
            size = 12 * self._frames_a_chunk * self._rows / 1e6
            raise FileFormatError(
                f"{self._scratch}: no room for a {size:.0f} MB chunk of clip frames ({error.strerror or error})"
            ) from None

    def _submit(self, chunk: _Chunk, following: _Chunk | None) -> None:
        """``chunk`` to a writer, its copies waited for (and the oldest layers, while every writer has one);
        ``following``: the next chunk, whose first frame the layer also holds."""
        for copy in chunk.copies:
            self._copied(copy)
        chunk.close()
        self._open.remove(chunk)
        own = tuple(chunk.times)
        times = own if following is None else (*own, following.times[0])
        name = f"{self.output.stem}.{own[0]:g}-{own[-1]:g}.usdc"
        label = str(clip_folder(self.output) / name)
        job = ClipJob(
            str(self._folder / name), label, str(chunk.path), self._rows, times, self._prims,
            next_buffer=None if following is None else str(following.path),
        )  # fmt: skip
        self._pending.append((self._submit_job(write_clip, job), chunk.path))
        self._layers.append((name, own[0], times[-1]))
        while len(self._pending) > self._count:  # a chunk a writer in memory, however long the bake
            self._wait_oldest()

    def _submit_job(self, function, *args) -> Future:
        """``function(*args)`` on a writer; a submission may start a writer (without the main module)."""
        try:
            with contextlib.nullcontext() if self._forked else _main_left_out():
                return self._pool.submit(function, *args)
        except BrokenProcessPool:
            raise _writers_lost() from None

    def _wait_oldest(self) -> None:
        future, buffer = self._pending.pop(0)
        try:
            future.result()
        except BrokenProcessPool:
            raise _writers_lost() from None
        # The layer before (submitted, so waited for, first) read this chunk's first frame too.
        self._copier.submit(_remove, buffer)  # its pages freed there, not on this thread

    def hand_over(self) -> None:
        """Hand the last chunks to the writers: every layer is named (:meth:`author` may follow) and may
        still be being written."""
        for chunk in (self._full, self._filling):
            if chunk is not None and chunk.times:
                self._closing.append((chunk, None))
        self._full = self._filling = None
        while self._closing:
            self._submit(*self._closing.popleft())

    def finish(self) -> None:
        """Hand the last chunks to the writers and wait for every layer."""
        self.hand_over()
        while self._pending:
            self._wait_oldest()

    def author(self, stage, defaults: dict[str, dict]) -> None:
        """Write the manifest and the rest layer into the clips folder and author each clipped prim's value
        clips on ``stage`` (the output's stage, whose root layer must hold no value of the clipped
        attributes: ``defaults`` has them, prim path -> attribute name -> value)."""
        from pxr import Sdf, Usd, UsdGeom

        stem, name = self.output.stem, clip_folder(self.output).name
        manifest = Sdf.Layer.CreateAnonymous(".usda")
        rest = Sdf.Layer.CreateAnonymous(".usdc")
        for layer, with_values in ((manifest, False), (rest, True)):
            authored = Usd.Stage.Open(layer)
            for prim in self._prims:
                geometry = UsdGeom.PointBased(authored.OverridePrim(prim.path))
                attributes = {"points": geometry.CreatePointsAttr(), "extent": geometry.CreateExtentAttr()}
                if prim.normal_count:
                    attributes["normals"] = geometry.CreateNormalsAttr()
                for attribute_name, attribute in attributes.items() if with_values else ():
                    value = defaults.get(prim.path, {}).get(attribute_name)
                    if value is not None:
                        attribute.Set(value)
            del authored
        manifest.Export(str(self._folder / f"{stem}.manifest.usda"))
        rest.Export(str(self._folder / f"{stem}.rest.usdc"))
        assets = [Sdf.AssetPath(f"./{name}/{layer}") for layer, _, _ in self._layers]
        for prim in self._prims:
            api = Usd.ClipsAPI(stage.GetPrimAtPath(prim.path))
            api.SetClipAssetPaths(assets)
            api.SetClipPrimPath(prim.path)
            api.SetClipManifestAssetPath(Sdf.AssetPath(f"./{name}/{stem}.manifest.usda"))
            api.SetClipActive([(first, float(i)) for i, (_, first, _) in enumerate(self._layers)])
            # One identity mapping (no time twice: a repeated time would be a jump, sampled just before).
            api.SetClipTimes([(t, t) for t in sorted({t for _, first, last in self._layers for t in (first, last)})])

    @property
    def rest_layer(self) -> str:
        """The rest layer as the output's sublayer names it."""
        return f"./{clip_folder(self.output).name}/{self.output.stem}.rest.usdc"

    def commit(self) -> None:
        """Move the clips folder into place (an older output's clips go)."""
        target = clip_folder(self.output)
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
        os.replace(self._folder, target)
        self._committed = True
