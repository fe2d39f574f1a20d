"""A bake's value-clip layers (``bake_usd(clip_writers=N)``), written by N worker processes.

The animated point prims' samples are written as value-clip layers side by side rather than one after
another in the baking process (usd-core's ``Set`` and ``Save`` hold Python's GIL: threads would take
turns). The baking process computes each frame into a chunk's shared buffer (a file in ``/dev/shm`` where
it has room for the chunks alive at once, else in the temporary folder) and hands the full chunk to a
writer process, which copies it into usd-core's arrays and saves the chunk's clip layer. Beside ``wave.usdc``:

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

import contextlib
import mmap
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
    "FORK_SERVER_PRELOAD",
    "MAX_CLIP_WRITERS",
    "ClipJob",
    "ClipPrim",
    "ClipWriters",
    "clip_folder",
    "write_clip",
]

CHUNK_BYTES = 128 << 20
"""A chunk's samples at most (its shared buffer), unless one frame is larger. Each chunk's layer also holds
the next chunk's first frame, so larger chunks write fewer repeated frames; at most a chunk a writer,
the two being filled and the next one (made ready) are in memory at once."""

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
    """A chunk for a writer: the layer to write, the shared buffer ([len(times), rows, 3] float32) and what
    its rows are."""

    layer: str
    label: str
    buffer: str
    rows: int
    times: tuple[float, ...]
    prims: tuple[ClipPrim, ...]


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

    data = np.memmap(job.buffer, dtype=np.float32, mode="r", shape=(len(job.times), job.rows, 3))
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    stage = Usd.Stage.Open(layer)
    attributes = []  # made before the change block: a stage does not recompose inside one
    for prim in job.prims:
        geometry = UsdGeom.PointBased(stage.OverridePrim(prim.path))
        normals = geometry.CreateNormalsAttr() if prim.normal_count else None
        attributes.append((prim, geometry.CreatePointsAttr(), geometry.CreateExtentAttr(), normals))
    with Sdf.ChangeBlock():
        for prim, points, extent, normals in attributes:
            for row, time in enumerate(job.times):
                values, view = vt_points(prim.point_count)
                np.copyto(view, data[row, prim.offset : prim.offset + prim.point_count])
                points.Set(values, time)
                extent.Set(UsdGeom.PointBased.ComputeExtent(values), time)
                if normals is not None:
                    start = prim.offset + prim.point_count
                    values, view = vt_points(prim.normal_count)
                    np.copyto(view, data[row, start : start + prim.normal_count])
                    normals.Set(values, time)
    del data
    layer.Export(job.layer)
    return job.layer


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


def shared_buffer(path: Path, shape: tuple[int, ...]) -> np.ndarray:
    """A float32 array of ``shape`` over a new file at ``path``, shared with any process that maps the file.

    On Linux the file's pages are allocated (``posix_fallocate``) and mapped (``MAP_POPULATE``) here, in
    two calls, so that writing into the array takes no page fault (a fault a 4 KiB page otherwise), and a
    folder without room is an ``OSError`` here rather than a bus error at the first write past its end.
    Elsewhere a ``numpy.memmap``.
    """
    if not (hasattr(os, "posix_fallocate") and hasattr(mmap, "MAP_POPULATE")):
        return np.memmap(path, dtype=np.float32, mode="w+", shape=shape)
    count = int(np.prod(shape))
    size = 4 * max(count, 1)  # a mapping is never empty
    handle = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.posix_fallocate(handle, 0, size)
        mapping = mmap.mmap(handle, size, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE)
    finally:
        os.close(handle)
    return np.frombuffer(mapping, dtype=np.float32, count=count).reshape(shape)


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


class _Chunk:
    """A chunk of ``frames`` frames: its shared buffer ([frames + 1, rows, 3]: its frames, then the next
    chunk's first, so that a clip interpolates up to the next clip's first sample as one layer would) and
    the times given so far."""

    def __init__(self, path: Path, frames: int, rows: int):
        self.path, self.frames = path, frames
        try:
            self.buffer = shared_buffer(path, (frames + 1, rows, 3))
        except OSError as error:
            size = 12 * (frames + 1) * rows / 1e6
            raise FileFormatError(
                f"{path.parent}: no room for a {size:.0f} MB chunk of clip frames ({error.strerror or error})"
            ) from None
        self.times: list[float] = []


class ClipWriters:
    """``count`` writer processes and the chunks they write, for one output (a context manager).

    Made before the bake reads its stage, so that the writers fork from a process with one thread. Then
    :meth:`start` names the clipped prims; :meth:`frame` gives the buffer rows a frame is computed into and
    :meth:`frame_done` says it is; :meth:`finish` waits for every layer; :meth:`author` writes the manifest
    and the rest layer and authors the clips on the output's stage; :meth:`commit` moves the clips into
    place. Leaving the block without :meth:`commit` removes everything written.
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
        self._made = 0  # chunks made, for their buffers' names
        # The next chunk's buffer is made on this thread while the one before fills (no Warp, no usd-core).
        self._maker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="warp_skin_clip_chunks")
        self._next: Future | None = None

    def __enter__(self) -> ClipWriters:
        return self

    def __exit__(self, *error) -> None:
        for future, _ in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._maker.shutdown(wait=True, cancel_futures=True)
        self._filling = self._full = self._next = None
        if self._scratch is not None:
            shutil.rmtree(self._scratch, ignore_errors=True)
        if not self._committed:
            shutil.rmtree(self._folder, ignore_errors=True)

    def start(self, prims: list[tuple[str, int, int]], frame_count: int) -> None:
        """The clipped prims as (path, point count, normal count), and the number of frames to come."""
        offset, laid_out = 0, []
        for path, points, normals in prims:
            laid_out.append(ClipPrim(path, points, normals, offset))
            offset += points + normals
        self._prims, self._rows = tuple(laid_out), offset
        by_size = max(1, CHUNK_BYTES // max(1, 12 * offset))
        by_writers = -(-frame_count // self._count)  # a chunk a writer, where chunks that size fit
        self._frames_a_chunk = max(1, min(by_size, by_writers))
        self._frames_unassigned = frame_count
        # At most a chunk a writer, the two being filled and the next are alive at once.
        self._scratch = _scratch_folder((self._count + 3) * 4 * (self._frames_a_chunk + 1) * self._rows * 3)
        self._next = self._make_chunk()

    def _make_chunk(self) -> Future | None:
        """The next chunk (the last one just big enough), made on the maker thread; None: every frame to
        come has its chunk."""
        frames = min(self._frames_a_chunk, self._frames_unassigned)
        if frames <= 0:
            return None
        self._frames_unassigned -= frames
        self._made += 1
        return self._maker.submit(_Chunk, self._scratch / f"chunk{self._made}.f32", frames, self._rows)

    @property
    def prims(self) -> tuple[ClipPrim, ...]:
        """The clipped prims, in :meth:`start`'s order."""
        return self._prims

    def frame(self, time: float) -> np.ndarray:
        """shape [rows, 3] float32: the buffer rows to compute the frame at ``time`` into (each prim's rows
        from its :attr:`ClipPrim.offset`). Times come in increasing order."""
        if self._filling is None:
            if self._next is None:
                raise UsageError("ClipWriters.frame: more frames than start() was told of")
            self._filling = self._next.result()
            self._next = self._make_chunk()  # made while this one fills
        chunk = self._filling
        chunk.times.append(float(time))
        return chunk.buffer[len(chunk.times) - 1]

    def frame_done(self) -> None:
        """The frame last given by :meth:`frame` is computed: it also ends the full chunk before it, which
        goes to a writer; its own chunk, once full, waits for the next frame."""
        chunk = self._filling
        if self._full is not None:
            self._full.buffer[-1] = chunk.buffer[len(chunk.times) - 1]
            self._submit(self._full, chunk.times[-1])
            self._full = None
        if len(chunk.times) == chunk.frames:
            self._full, self._filling = chunk, None

    def _submit(self, chunk: _Chunk, next_time: float | None) -> None:
        own = tuple(chunk.times)
        times = own if next_time is None else (*own, next_time)
        if isinstance(chunk.buffer, np.memmap):
            chunk.buffer.flush()
        chunk.buffer = None
        name = f"{self.output.stem}.{own[0]:g}-{own[-1]:g}.usdc"
        label = str(clip_folder(self.output) / name)
        job = ClipJob(str(self._folder / name), label, str(chunk.path), self._rows, times, self._prims)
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
        with contextlib.suppress(FileNotFoundError):
            os.unlink(buffer)

    def finish(self) -> None:
        """Hand the last chunks to the writers and wait for every layer."""
        for chunk in (self._full, self._filling):
            if chunk is not None and chunk.times:
                self._submit(chunk, None)
        self._full = self._filling = None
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
