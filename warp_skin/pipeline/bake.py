"""UsdSkel baked to point caches, a drop-in for ``UsdSkel.BakeSkinning``: the same stage, flattened, with
every skinned prim's ``points`` (and ``normals`` where it has them, and ``extent``) time-sampled at each
frame in the prim's own space, rigid gprims' transforms baked, and the skinning bindings taken off, as
BakeSkinning leaves them (SkelRoots become Xforms, skinned prims bind no skeleton). Instanced SkelRoots
are baked too (BakeSkinning skips them): each instance that holds a skinned prim is made an ordinary
prim in the output, so that its prims can hold their own samples.

Per joint everything comes from usd-core (:mod:`warp_skin.io.usd_scene`); per point, the Deformer's kernels.
For linear blending the skeleton-to-prim transform ``S . M^-1`` is folded into the joints' transforms
(one matrix product a joint); for dual quaternions it is applied to the skinned points after, so that
the blend stays UsdSkel's.

With ``clip_writers``, the animated point prims' samples are written as value-clip layers by worker
processes, so that the layers are encoded and saved side by side rather than one after another here
(usd-core's ``Set`` and ``Save`` hold Python's GIL: threads would take turns). This process computes each
frame into a chunk's shared buffer (a file in ``/dev/shm`` where there is one) and hands the full chunk to
a writer process, which copies it into usd-core's arrays and saves the chunk's clip layer. Beside
``wave.usdc``:

- ``wave.clips/wave.<first>-<last>.usdc``: a chunk's samples of every clipped prim's ``points``,
  ``normals`` (where baked) and ``extent``, and the next chunk's first sample (so that a reader between
  two clips interpolates as in one layer);
- ``wave.clips/wave.manifest.usda``: the attributes the clips hold;
- ``wave.clips/wave.rest.usdc``: those attributes' default values (the prims' own), a sublayer of the
  output weaker than the clips, so that the stage's defaults are BakeSkinning's (a default in the
  output's own layer would hide the clips' samples).

The writers are forked where this process has one thread (Linux), else started by a fork server (or
spawned where there is none), as a forked child of a threaded process can deadlock; as with any
process pool, a script that bakes must guard its entry point (``if __name__ == "__main__":``). The clips
go to a temporary folder renamed into place at the end, so a failed bake leaves an older output and its
clips as they were.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import shutil
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, make_folders
from ..errors import FileFormatError, UsageError, require
from ..io.usd import vt_points
from ..io.usd_scene import USD_SCENE_SUFFIXES, UsdScene, UsdSkin, load_usd
from ..model.checks import whole_number
from .animation import bound_mesh, bound_shapes

__all__ = ["CHUNK_BYTES", "MAX_CLIP_WRITERS", "BakeReport", "ClipWriters", "bake_usd", "clip_folder", "write_clip"]

_OUTPUT_SUFFIXES = (".usd", ".usda", ".usdc")


@dataclass(frozen=True)
class BakeReport:
    """What a bake wrote: the output file, the frames, and the prims whose points or transforms it baked."""

    output: Path
    frames: tuple[float, ...]
    point_prims: tuple[str, ...]
    xform_prims: tuple[str, ...]
    notices: tuple[str, ...] = ()
    """What was read leniently, as BakeSkinning reads it (:attr:`~warp_skin.io.usd_scene.UsdScene.notices`)."""
    clips: Path | None = None
    """The folder of the value-clip layers holding the point samples (``clip_writers``), or None."""


class _SkinBaker:
    """One skinned prim's Deformer and its per-frame results (points, normals) in the prim's space."""

    def __init__(self, scene: UsdScene, skin: UsdSkin, device, threads):
        from ..device.deformer import Deformer

        self.scene, self.skin = scene, skin
        bound = bound_mesh(skin)  # geomBindTransform first, as UsdSkel applies it
        self.rest_normals, self.normal_points = bound.normals, bound.normal_points
        shapes = None if skin.shapes is None else bound_shapes(skin)
        self.deformer = Deformer(skin.capture, bound.points, device=device, threads=threads, shapes=shapes)

    def frame(self, time: float, out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(points [point_count, 3], normals [normal_count, 3] or None) at ``time``, in the prim's space;
        the points written into ``out`` (float32 [point_count, 3]) when given."""
        skin, scene = self.skin, self.scene
        xforms = scene.skinning_xforms(skin, time)
        to_prim = scene.to_prim(skin, time)
        weights = scene.shape_weights(skin, time)
        options = {"shape_weights": weights} if weights is not None else {}
        linear = skin.method == "linear"
        if linear:
            xforms = xforms @ to_prim  # p . X_k . T for every k: the same sum
            points = self.deformer.deform(xforms, method=skin.method, out=out, **options)
        else:
            points = self.deformer.deform(xforms, method=skin.method, **options)
            points = points @ to_prim[:3, :3].astype(np.float32) + to_prim[3, :3].astype(np.float32)
            if out is not None:
                out[...] = points
                points = out
        normals = None
        if self.rest_normals is not None:
            with_offsets = options if skin.shapes is not None and skin.shapes.has_normal_offsets else {}
            if linear:
                # UsdSkel's linear normals: sum_k w_k n . (M_k^-1)^T, then unit length. As directions
                # blended by the joints' inverse transposes, that is the vector kernel's sum.
                inverse_transposes = np.zeros_like(xforms)
                inverse_transposes[:, :3, :3] = np.linalg.inv(xforms[:, :3, :3]).transpose(0, 2, 1)
                inverse_transposes[:, 3, 3] = 1.0
                moved = self.deformer.deform_vectors(
                    self.rest_normals,
                    inverse_transposes,
                    kind="vector",
                    vector_points=self.normal_points,
                    **with_offsets,
                )
            else:
                moved = self.deformer.deform_vectors(
                    self.rest_normals,
                    xforms,
                    kind="normal",
                    vector_points=self.normal_points,
                    method=skin.method,
                    **with_offsets,
                )
                moved = moved @ np.linalg.inv(to_prim[:3, :3]).T.astype(np.float32)
            lengths = np.linalg.norm(moved, axis=1, keepdims=True)
            normals = moved / np.where(lengths > 0, lengths, 1.0)
        return points, normals

    def close(self) -> None:
        self.deformer.close()


def bake_usd(
    source,
    output,
    *,
    frames=None,
    device=None,
    threads: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    clip_writers: int = 0,
) -> BakeReport:
    """Bake a UsdSkel stage's skinning into a new USD file, as ``UsdSkel.BakeSkinning`` would.

    Args:
        source: a ``.usd``/``.usda``/``.usdc``/``.usdz`` stage.
        output: the baked file, ``.usd``, ``.usda`` or ``.usdc`` (written atomically).
        frames: time codes to bake; None: every frame of the stage's range and every time its
            animations are sampled at (:meth:`~warp_skin.io.usd_scene.UsdScene.sample_times`), as
            BakeSkinning bakes.
        device: Warp device for the kernels; threads: CPU chunks (see :class:`~warp_skin.Deformer`).
        progress: called with (frames done, frames in all) after each frame.
        clip_writers: 0 writes every sample into the output's layer, as BakeSkinning does. N > 0: the
            animated point prims' samples go to value-clip layers written by N worker processes, in
            ``<stem>.clips/`` beside the output (see this module's docstring); the output opens
            as the same stage, its defaults from a sublayer there. The frames are then baked in
            increasing order.

    Raises:
        MissingPackageError: usd-core is not installed.
        FileFormatError, ShapeError: what :func:`warp_skin.io.usd_scene.load_usd` and the blend shape
            weights refuse, naming the file and the prim or attribute.
    """
    require("pxr", "usd", "USD baking")

    output = Path(output)
    if output.suffix.lower() not in _OUTPUT_SUFFIXES:
        raise UsageError(f"output: {output}: a baked stage is {', '.join(_OUTPUT_SUFFIXES)}")
    if Path(source).suffix.lower() not in USD_SCENE_SUFFIXES:
        raise UsageError(f"source: {source}: USD scenes are {', '.join(USD_SCENE_SUFFIXES)}")
    clip_writers = whole_number("clip_writers", clip_writers, 0, MAX_CLIP_WRITERS, error=UsageError)
    make_folders(output)
    with contextlib.ExitStack() as stack:
        # The writers start first, while this process has one thread (they are forked then).
        writers = stack.enter_context(ClipWriters(output, clip_writers)) if clip_writers else None
        return _bake(source, output, frames, device, threads, progress, writers)


def _bake(source, output: Path, frames, device, threads, progress, writers: ClipWriters | None) -> BakeReport:
    """:func:`bake_usd` past its checks, its clip writers (or None) started."""
    from pxr import Sdf, Usd, UsdGeom, Vt

    scene = load_usd(source, faces=False)  # a bake writes points, never the topology
    times = [float(f) for f in (scene.sample_times() if frames is None else frames)]
    if not times:
        raise UsageError("frames: none to bake")
    if writers is not None:
        times = sorted(set(times))  # clips take consecutive ranges of time
    baked = Usd.Stage.Open(scene.stage.Flatten())
    _uninstance(baked, [skin.path for skin in scene.skins])
    points_skins = [s for s in scene.skins if s.kind == "points"]
    xform_skins = [s for s in scene.skins if s.kind == "xform"]
    bakers = [_SkinBaker(scene, skin, device, threads) for skin in points_skins]
    try:
        targets = []
        for skin in points_skins:
            prim = baked.GetPrimAtPath(skin.path)
            geometry = UsdGeom.PointBased(prim)
            normals_attr = geometry.GetNormalsAttr() if skin.mesh.normals is not None else None
            targets.append((geometry.GetPointsAttr(), normals_attr, geometry.GetExtentAttr()))
        for skin in xform_skins:
            xformable = UsdGeom.Xformable(baked.GetPrimAtPath(skin.path))
            xformable.ClearXformOpOrder()
            xformable.AddTransformOp()
        # As BakeSkinning: a prim nothing animates gets its skinned points (or transform) as the default
        # value alone, computed once; the others a sample at each time.
        static = {s.path for s in scene.skins if scene.is_static(s)} if frames is None else set()
        if static >= {s.path for s in scene.skins}:
            times = times[:1]
        clipped = [] if writers is None or len(times) < 2 else [b for b in bakers if b.skin.path not in static]
        if clipped:
            writers.start([(b.skin.path, b.skin.mesh.point_count, _normal_count(b)) for b in clipped], len(times))
        for done, time in enumerate(times, 1):
            code = Usd.TimeCode(time)
            if clipped:
                _clip_frame(writers, clipped, time)
            live = [(b, t) for b, t in zip(bakers, targets, strict=True)
                    if (done == 1 or b.skin.path not in static) and b not in clipped]  # fmt: skip
            arrays = [vt_points(baker.skin.mesh.point_count) for baker, _ in live]
            results = [baker.frame(time, out=view) for (baker, _), (_, view) in zip(live, arrays, strict=True)]
            with Sdf.ChangeBlock():
                for (values, _), (_, normals), (baker, (points_attr, normals_attr, extent_attr)) in zip(
                    arrays, results, live, strict=True
                ):
                    at = Usd.TimeCode.Default() if baker.skin.path in static else code
                    points_attr.Set(values, at)
                    if normals_attr is not None and normals is not None:
                        normals_attr.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(normals, dtype=np.float32)), at)
                    # usd-core's own extent, one pass in C++ (faster than numpy's min over axis 0 of [N, 3]).
                    extent_attr.Set(UsdGeom.PointBased.ComputeExtent(values), at)
                for skin in xform_skins:
                    if done > 1 and skin.path in static:
                        continue
                    matrix = scene.rigid_xform(skin, time)
                    op = UsdGeom.Xformable(baked.GetPrimAtPath(skin.path)).GetOrderedXformOps()[0]
                    op.Set(_gf_matrix(matrix), Usd.TimeCode.Default() if skin.path in static else code)
            if progress is not None:
                progress(done, len(times))
    finally:
        for baker in bakers:
            baker.close()
    _unbind(baked, scene)
    if len(times) > 1:
        baked.SetStartTimeCode(min(times[0], baked.GetStartTimeCode()))
        baked.SetEndTimeCode(max(times[-1], baked.GetEndTimeCode()))
    if clipped:
        writers.finish()
        writers.author(baked, _take_defaults(baked, [b.skin.path for b in clipped]))
    layer = baked.GetRootLayer()
    del baked  # no stage composes the layer now: its sublayer (in the clips folder) is not there yet
    if clipped:
        layer.subLayerPaths.append(writers.rest_layer)
    with atomic_path(output) as temporary:
        # The temporary name keeps the output's suffix, so the layer is written in its format.
        layer.Export(str(temporary), args={"format": _format(output)})
        if clipped:
            writers.commit()
    return BakeReport(
        output=output,
        frames=() if static >= {s.path for s in scene.skins} else tuple(times),
        point_prims=tuple(s.path for s in points_skins),
        xform_prims=tuple(s.path for s in xform_skins),
        notices=tuple(scene.notices),
        clips=clip_folder(output) if clipped else None,
    )


def _normal_count(baker: _SkinBaker) -> int:
    return 0 if baker.rest_normals is None else len(baker.rest_normals)


def _clip_frame(writers: ClipWriters, bakers: list, time: float) -> None:
    """The clipped prims' points and normals at ``time``, computed into the clip writers' buffer."""
    rows = writers.frame(time)
    for baker, prim in zip(bakers, writers.prims, strict=True):
        points = rows[prim.offset : prim.offset + prim.point_count]
        _, normals = baker.frame(time, out=points)
        if prim.normal_count and normals is not None:
            rows[prim.offset + prim.point_count : prim.offset + prim.point_count + prim.normal_count] = normals
    writers.frame_done()


def _take_defaults(stage, paths: list[str]) -> dict[str, dict]:
    """The default values of the clipped prims' points, normals and extent, cleared from ``stage`` (a
    local default would hide the clips' samples): prim path -> attribute name -> value."""
    from pxr import UsdGeom

    defaults = {}
    for path in paths:
        geometry = UsdGeom.PointBased(stage.GetPrimAtPath(path))
        values = {}
        for name, attribute in (("points", geometry.GetPointsAttr()), ("normals", geometry.GetNormalsAttr()),
                                ("extent", geometry.GetExtentAttr())):  # fmt: skip
            if attribute and attribute.HasAuthoredValue():
                value = attribute.Get()
                if value is not None:
                    values[name] = value
                attribute.ClearDefault()
        defaults[path] = values
    return defaults


def _format(output: Path) -> str:
    """The Sdf file format a baked file is written in (``.usd`` is crate, as usd-core writes it)."""
    return "usda" if output.suffix.lower() == ".usda" else "usdc"


def _gf_matrix(matrix: np.ndarray):
    from pxr import Gf

    return Gf.Matrix4d(*(float(v) for v in np.asarray(matrix, dtype=np.float64).reshape(-1)))


def _uninstance(stage, paths: list[str]) -> None:
    """Make every instance that holds a skinned prim an ordinary prim, so that its prims can take the
    baked samples (BakeSkinning skips instances; a bake should not)."""
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        while prim and prim.IsInstanceProxy():
            ancestor = prim.GetParent()
            while ancestor and not ancestor.IsInstance():
                ancestor = ancestor.GetParent()
            if not ancestor:
                break
            ancestor.SetInstanceable(False)
            prim = stage.GetPrimAtPath(path)


def _unbind(stage, scene: UsdScene) -> None:
    """Take the skinning off, as BakeSkinning does: SkelRoots become Xforms, baked prims bind no skeleton."""
    from pxr import Usd, UsdSkel

    roots = [p.GetPath() for p in stage.Traverse(Usd.TraverseInstanceProxies()) if p.IsA(UsdSkel.Root)]
    for path in roots:  # collected first: retyping a prim recomposes the stage under a traversal
        prim = stage.GetPrimAtPath(path)
        if prim and not prim.IsInstanceProxy():
            prim.SetTypeName("Xform")
    for skin in scene.skins:
        prim = stage.GetPrimAtPath(skin.path)
        if prim and not prim.IsInstanceProxy():
            relationship = prim.GetRelationship("skel:skeleton")
            if relationship:
                relationship.SetTargets([])
            else:
                prim.CreateRelationship("skel:skeleton").SetTargets([])


# --- value clips written by worker processes --------------------------------------------------------
CHUNK_BYTES = 128 << 20
"""A chunk's samples at most (its shared buffer), unless one frame is larger. Each chunk's layer also holds
the next chunk's first frame, so larger chunks write fewer repeated frames; at most a chunk a writer
and the two being filled are in memory at once."""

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
    """A writer's start: usd-core imported before its first chunk comes; an interrupt (Ctrl-C reaches the
    whole process group) left to the baking process, which stops the writers and removes their layers."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from pxr import Sdf, Usd, UsdGeom  # noqa: F401


def _single_threaded() -> bool:
    try:
        return len(os.listdir("/proc/self/task")) == 1
    except OSError:
        return False


def _context():
    if sys.platform.startswith("linux") and _single_threaded():
        return multiprocessing.get_context("fork")
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def _writers_lost() -> UsageError:
    return UsageError(
        "clip_writers: a writer process ended abruptly (killed, out of memory, or started from a script that "
        "bakes outside an 'if __name__ == \"__main__\":' block, which each writer then runs again)"
    )


class _Chunk:
    """A chunk being filled: its shared buffer ([frames + 1, rows, 3]: its frames, then the next chunk's
    first, so that a clip interpolates up to the next clip's first sample as one layer would) and times."""

    def __init__(self, path: Path, frames: int, rows: int):
        self.path = path
        self.buffer = np.memmap(path, dtype=np.float32, mode="w+", shape=(frames + 1, rows, 3))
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
        self._pool = ProcessPoolExecutor(max_workers=count, mp_context=_context(), initializer=_prepare_writer)
        for _ in range(count):  # every writer starts now and imports usd-core while the bake reads its stage
            self._submit_job(int)
        self._count = count
        shared = Path("/dev/shm")
        self._scratch = Path(tempfile.mkdtemp(prefix="warp_skin_clips_", dir=shared if shared.is_dir() else None))
        self._folder = Path(tempfile.mkdtemp(prefix=f".{self.output.stem}.clips.", dir=self.output.parent))
        self._committed = False
        self._pending: list[tuple[Future, Path]] = []
        self._layers: list[tuple[str, float, float]] = []  # (asset name, first time, last time written)
        self._prims: tuple[ClipPrim, ...] = ()
        self._rows = 0
        self._frames_a_chunk = 1
        self._filling: _Chunk | None = None
        self._full: _Chunk | None = None
        self._made = 0  # chunks made, for their buffers' names

    def __enter__(self) -> ClipWriters:
        return self

    def __exit__(self, *error) -> None:
        for future, _ in self._pending:
            future.cancel()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._filling = self._full = None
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

    @property
    def prims(self) -> tuple[ClipPrim, ...]:
        """The clipped prims, in :meth:`start`'s order."""
        return self._prims

    def frame(self, time: float) -> np.ndarray:
        """shape [rows, 3] float32: the buffer rows to compute the frame at ``time`` into (each prim's rows
        from its :attr:`ClipPrim.offset`). Times come in increasing order."""
        if self._filling is None:
            self._made += 1
            self._filling = _Chunk(self._scratch / f"chunk{self._made}.f32", self._frames_a_chunk, self._rows)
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
        if len(chunk.times) == self._frames_a_chunk:
            self._full, self._filling = chunk, None

    def _submit(self, chunk: _Chunk, next_time: float | None) -> None:
        own = tuple(chunk.times)
        times = own if next_time is None else (*own, next_time)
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
        try:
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
