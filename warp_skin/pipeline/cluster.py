"""Frame ranges over a Dask cluster (or in this process), resumable, with nothing half-written.

:func:`animate_to_files` cuts a frame range into chunks. Each chunk is one task: the worker loads the
job's files once (cached by their content hash), deforms the chunk's frames as batched poses, writes
each frame atomically under its deterministic name (the ``$F`` pattern) and returns only small manifest
rows: no mesh data goes through the scheduler. A chunk whose frames fail is retried (only its missing
frames) up to ``retries`` times; a worker that dies mid-chunk has its chunk rerun elsewhere by Dask; a
rerun with ``skip_existing`` writes only the missing frames. Two tasks writing the same frame never mix:
each writes a temporary file and renames it into place.

Dask (``pip install 'warp-skin[cluster]'``) is needed only for a cluster: ``client=None`` runs the same
chunks in this process, writing each frame on a writer thread while the next one is computed. A farm that
hands out frame ranges itself (Deadline, OpenCue, PDG) runs ``warp-skin animate --frames A-B`` per task,
with the same names and the same atomic writes.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ..atomic import make_folders
from ..errors import UsageError, require
from .animation import expand_frame_tokens, has_frame_token
from .job import AnimateJob, deform_options, open_source, resolved
from .overlap import write_each
from .writers import writer_for

__all__ = ["AnimateJob", "Connection", "Manifest", "animate_to_files", "connect"]


@dataclass
class Manifest:
    """What a run wrote: ``frames`` maps a frame to its row (path, bytes, sha256, worker, seconds)."""

    frames: dict = field(default_factory=dict)
    skipped: list = field(default_factory=list)
    failed: dict = field(default_factory=dict)  # frame -> error
    retried: int = 0
    seconds: float = 0.0
    notices: list = field(default_factory=list)  # lines about the run as a whole (a lenient read, attributes)

    @property
    def written(self) -> int:
        return len(self.frames)

    def failed_ranges(self) -> list[str]:
        """The failed frames as ranges: ``["5-8", "12"]``."""
        frames, ranges = sorted(self.failed), []
        for frame in frames:
            if ranges and frame - ranges[-1][1] == 1:
                ranges[-1][1] = frame
            else:
                ranges.append([frame, frame])
        return [f"{a:g}" if a == b else f"{a:g}-{b:g}" for a, b in ranges]

    def summary(self) -> str:
        rate = self.written / self.seconds if self.seconds > 0 else 0.0
        line = (
            f"{self.written} frames written, {len(self.skipped)} skipped, {self.retried} retried, "
            f"{len(self.failed)} failed in {self.seconds:.1f} s ({rate:.1f} frames/s)"
        )
        if self.failed:
            line += f"; failed frames {', '.join(self.failed_ranges())}: {next(iter(self.failed.values()))}"
        return line

    def to_json(self) -> dict:
        return {
            "frames": {f"{frame:g}": row for frame, row in sorted(self.frames.items())},
            "skipped": [f"{frame:g}" for frame in sorted(self.skipped)],
            "failed": {f"{frame:g}": error for frame, error in sorted(self.failed.items())},
            "retried": self.retried,
            "seconds": self.seconds,
        }


# --- on a worker ----------------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _is_usd(output: str) -> bool:
    return writer_for(output).value_clips


def clip_path(output, frames: list) -> Path:
    """The value-clip layer of a chunk of a USD output: ``wave.clips/wave.17-32.usdc`` beside ``wave.usd``."""
    output = Path(output)
    return output.parent / f"{output.stem}.clips" / f"{output.stem}.{min(frames):g}-{max(frames):g}.usdc"


def _deformed(job: AnimateJob, source, frames: list, neighbours: dict | None, reuse_buffers=None) -> Iterator:
    """The chunk's frames deformed, in order; with ``job.velocities``, each with its velocities from its
    neighbours in the whole run (``neighbours``: frame -> (previous, next) of the run's frame list), which
    are deformed too but not yielded. ``reuse_buffers``: ``animate_frames``' (without velocities)."""
    from .animation import animate_frames, with_velocities

    if not job.velocities:
        yield from animate_frames(source, frames, reuse_buffers=reuse_buffers, **deform_options(job, source))
        return
    wanted = set(frames)
    extra = {n for f in frames for n in (neighbours or {}).get(f, (None, None)) if n is not None}
    # In increasing order the chunk's frames and their neighbours are each frame's neighbours in the run.
    stream = sorted(wanted | extra)
    for frame in with_velocities(animate_frames(source, stream, **deform_options(job, source)), source.fps):
        if frame.frame in wanted:
            yield frame


def _render_usd_chunk(job: AnimateJob, frames: list, output: str, skip_existing: bool, neighbours=None) -> dict:
    """A chunk of a USD output: one value-clip layer with the chunk's time samples."""
    from .animation import combined_mesh, write_frames

    target = clip_path(output, frames)
    if skip_existing and target.is_file():
        return {"rows": {}, "skipped": list(frames), "failed": {}}
    source = open_source(job)
    start = time.perf_counter()
    try:
        write_frames(target, combined_mesh(source.skins), _deformed(job, source, frames, neighbours), fps=source.fps)
    except (OSError, ValueError) as error:
        return {"rows": {}, "skipped": [], "failed": dict.fromkeys(frames, f"{target}: {error}")}
    row = {"path": str(target), "bytes": target.stat().st_size, "sha256": _sha256(target),
           "worker": f"{socket.gethostname()}:{os.getpid()}",
           "seconds": round((time.perf_counter() - start) / len(frames), 6)}  # fmt: skip
    return {"rows": {frame: dict(row) for frame in frames}, "skipped": [], "failed": {}}


def write_clip_stage(output, chunks: list[list], fps: float) -> None:
    """The top-level USD stage of a chunked run: the mesh's topology once, and value clips that take each
    chunk's layer for its frames, in frame order (value clips, not sublayers: a sublayer's time samples
    would hide every weaker layer's, so only clips join samples from many layers)."""
    require("pxr", "usd", "USD output")
    from pxr import Sdf, Usd, UsdGeom

    from ..atomic import atomic_path

    output = Path(output)
    chunks = sorted(chunks, key=min)
    clips = [clip_path(output, frames) for frames in chunks]
    first_layer = Sdf.Layer.FindOrOpen(str(clips[0]))
    first_stage = Usd.Stage.Open(first_layer)
    root = first_stage.GetDefaultPrim()  # the mesh, or the root of a scene's meshes (one prim each)
    prim_path = root.GetPath()
    source_meshes = [p for p in Usd.PrimRange(root) if p.IsA(UsdGeom.Mesh)]
    manifest_path = clips[0].parent / f"{output.stem}.manifest.usda"
    manifest = Usd.ClipsAPI.GenerateClipManifestFromLayers([Sdf.Layer.FindOrOpen(str(c)) for c in clips], prim_path)
    with atomic_path(manifest_path) as temporary:
        manifest.Export(str(temporary))
    with atomic_path(output) as temporary:
        stage = Usd.Stage.CreateNew(str(temporary))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.GetStageUpAxis(first_stage))
        UsdGeom.SetStageMetersPerUnit(stage, UsdGeom.GetStageMetersPerUnit(first_stage))
        stage.SetTimeCodesPerSecond(fps)
        stage.SetFramesPerSecond(fps)
        for source in source_meshes:  # the topology once, in the top stage
            mesh = UsdGeom.Mesh.Define(stage, source.GetPath())
            for name in ("faceVertexCounts", "faceVertexIndices", "subdivisionScheme"):
                value = source.GetAttribute(name).Get()
                if value is not None:
                    mesh.GetPrim().CreateAttribute(name, source.GetAttribute(name).GetTypeName()).Set(value)
        top = stage.GetPrimAtPath(prim_path) or stage.DefinePrim(prim_path)
        stage.SetDefaultPrim(top)
        api = Usd.ClipsAPI(top)
        relative = [Sdf.AssetPath(str(c.relative_to(output.parent))) for c in clips]
        api.SetClipAssetPaths(relative)
        api.SetClipPrimPath(str(prim_path))
        api.SetClipManifestAssetPath(Sdf.AssetPath(str(manifest_path.relative_to(output.parent))))
        api.SetClipActive([(float(min(frames)), float(i)) for i, frames in enumerate(chunks)])
        api.SetClipTimes([(float(f), float(f)) for frames in chunks for f in sorted({min(frames), max(frames)})])
        stage.SetStartTimeCode(float(min(chunks[0])))
        stage.SetEndTimeCode(float(max(chunks[-1])))
        stage.GetRootLayer().Save()
        del stage


def render_chunk(
    job: AnimateJob, frames: list, output: str, skip_existing: bool = False, neighbours: dict | None = None
) -> dict:
    """Deform and write one chunk of frames; the task a worker runs (also used in-process).

    ``neighbours``: with ``job.velocities``, each frame's (previous, next) in the whole run.

    Returns:
        {"rows": {frame: row}, "skipped": [frames], "failed": {frame: error}}: small, for the scheduler.
    """
    from .animation import combined_mesh

    if _is_usd(output):
        return _render_usd_chunk(job, frames, output, skip_existing, neighbours)
    worker = f"{socket.gethostname()}:{os.getpid()}"
    targets = {frame: Path(expand_frame_tokens(output, frame)) for frame in frames}
    skipped = [frame for frame in frames if skip_existing and targets[frame].is_file()]
    todo = [frame for frame in frames if frame not in skipped]
    result = {"rows": {}, "skipped": skipped, "failed": {}}
    if not todo:
        return result
    source = open_source(job)
    mesh = combined_mesh(source.skins)
    colors = None
    if job.color:
        import numpy as np

        from .animation import weight_colors

        colors = np.concatenate([weight_colors(skin.capture) for skin in source.skins])
    start = time.perf_counter()

    frame_writer = writer_for(output)
    # What the frames share (the OBJ formatters' kernels), made here before the writer threads start;
    # on a worker's thread other than the main one the OBJ numbers are formatted in Python.
    options = frame_writer.prepare(mesh, colors=colors, capture_form=job.capture_form)

    def write(frame) -> tuple:
        target = targets[frame.frame]
        try:
            make_folders(target)
            try:
                frame_writer.write_frame(target, mesh, frame, options)
            finally:
                frame.release()  # its arrays may take a later batch (reuse_buffers below)
            return (
                frame.frame,
                {
                    "path": str(target),
                    "bytes": target.stat().st_size,
                    "sha256": _sha256(target),
                    "worker": worker,
                },
                None,
            )
        except (OSError, ValueError) as error:
            return frame.frame, None, f"{target}: {error}"

    def collect(outcome: tuple) -> None:
        frame, row, error = outcome
        if error is None:
            result["rows"][frame] = row
        else:
            result["failed"][frame] = error

    wanted = set(todo)

    def to_write() -> Iterator:
        # With velocities the skipped frames of the chunk are deformed too (their neighbours need them).
        deformed = _deformed(job, source, frames if job.velocities else todo, neighbours, frame_writer.frames_held)
        try:
            for frame in deformed:
                if frame.frame in wanted:
                    yield frame
        finally:
            deformed.close()

    write_each(to_write(), write, done=lambda frame, outcome: collect(outcome))
    seconds = (time.perf_counter() - start) / max(len(todo), 1)
    for row in result["rows"].values():
        row["seconds"] = round(seconds, 6)
    return result


# --- the driver -----------------------------------------------------------------------------------
def _quiet_worker() -> None:
    """Initialize Warp in a worker process this package started, as the command line does its own."""
    from .._runtime import quiet_warp

    quiet_warp()


@dataclass
class Connection:
    """A Dask client from :func:`connect` and the local cluster it started (None for a scheduler's
    address): :meth:`close` ends both."""

    client: object
    cluster: object | None = None

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


@contextlib.contextmanager
def _interrupts_ignored():
    """SIGINT ignored while the local cluster's worker processes start, so that they are born ignoring it
    (Python installs no KeyboardInterrupt handler in a process that starts so). Ctrl-C at a terminal
    reaches the whole process group: this process alone answers it (one line), and the workers end when
    it closes the cluster, their writes whole. Off the main thread signals cannot be set: nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def connect(scheduler: str) -> Connection:
    """A Dask client: ``"local:N"`` starts a local cluster of N worker processes on 127.0.0.1 (closed with
    the connection); anything else is a scheduler address (``tcp://host:8786``)."""
    require("dask.distributed", "cluster", "scheduler: a Dask cluster")
    from dask.distributed import Client, LocalCluster

    if scheduler.startswith("local:"):
        count = scheduler.split(":", 1)[1]
        if not count.isdigit() or int(count) < 1:
            raise UsageError(f"scheduler: {scheduler!r}: local:N needs a worker count, e.g. local:4")
        with _interrupts_ignored():  # the worker processes inherit it (below)
            cluster = LocalCluster(
                n_workers=int(count),
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                # Above CRITICAL: the scheduler logs a closed comm at CRITICAL (with a traceback) when a
                # Ctrl-C closes the cluster under a worker's write; the run says its own one line.
                silence_logs=logging.CRITICAL + 1,
            )
        client = Client(cluster)
        client.run(_quiet_worker)  # our own worker processes: no Warp banner or driver warning from them
        return Connection(client, cluster)
    if not re.fullmatch(r"(?:[a-z]+://)?[\w.\-\[\]:]+:\d+", scheduler):
        raise UsageError(f"scheduler: {scheduler!r} is not local:N nor a scheduler address like tcp://host:8786")
    try:
        return Connection(Client(scheduler, timeout="10s"))
    except (OSError, ValueError, TimeoutError) as error:
        raise UsageError(f"scheduler: {scheduler!r}: cannot reach the scheduler ({error})") from None


def animate_to_files(
    job: AnimateJob,
    frames,
    output,
    *,
    chunk: int = 16,
    client=None,
    retries: int = 2,
    skip_existing: bool = False,
    gpus_per_task: int = 0,
    on_progress=None,
) -> Manifest:
    """Write one file per frame of a job, in process or over a Dask cluster.

    Args:
        job: the files and options (:class:`AnimateJob`).
        frames: frame numbers.
        output: a pattern with ``$F``/``$F4`` (``out/skin.$F4.ply``; PLY, OBJ or Houdini geometry).
        chunk: frames a task.
        client: None (this process), a ``dask.distributed.Client``, or a scheduler string for
            :func:`connect` (``"local:4"``, ``"tcp://host:8786"``).
        retries: times a chunk's failed frames are tried again.
        skip_existing: leave frames whose file exists (resume a run).
        gpus_per_task: ask Dask for this many ``GPU`` resources a task (workers started with
            ``--resources GPU=1``, one per GPU).
        on_progress: called with the number of frames done after each chunk.

    Returns:
        the :class:`Manifest`; ``manifest.failed`` is empty when every frame was written.
    """
    job.check()
    output = str(output)
    frames = [float(f) for f in frames]
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise UsageError(f"chunk: {chunk!r} (at least 1)")
    if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
        raise UsageError(f"retries: {retries!r} (0 or more)")
    usd = _is_usd(output)
    if len(frames) > 1 and not usd and not has_frame_token(output):
        raise UsageError(f"{output}: {len(frames)} frames need $F or $F4 in the name (or a .usd output)")
    names = [expand_frame_tokens(output, f) for f in frames]
    if not usd and len(set(names)) != len(names):
        raise UsageError(f"{output}: two frames map to one file name (fractional frames need $FF)")
    if usd and job.color:
        raise UsageError("color: PLY vertex colours; a USD output has none")
    neighbours = None
    if job.velocities:
        from .animation import check_velocity_output

        check_velocity_output(output, frames)
        neighbours = {f: (frames[i - 1] if i else None, frames[i + 1] if i + 1 < len(frames) else None)
                      for i, f in enumerate(frames)}  # fmt: skip
    chunks = [frames[i : i + chunk] for i in range(0, len(frames), chunk)]
    from .animation import houdini_attribute_changes
    from .scene import frame_poses

    # Every input and every frame's pose checked here, before a task is sent or a frame written: a NaN
    # key at frame 900 fails the run now, not after 56 chunks have been written. Workers are sent the
    # job with its groups as point numbers (a group file read here, once).
    source = open_source(job)
    job = resolved(job, source)
    frame_poses(source, frames, deform_options(job, source)["shape_weights"])
    manifest, start = Manifest(), time.perf_counter()
    manifest.notices += [f"notice: {line}" for line in getattr(getattr(source, "scene", None), "notices", ())]
    changes = houdini_attribute_changes(source.skins) if job.houdini_attributes else None
    if changes is not None and changes.notice(source.skins[0].name):
        manifest.notices.append(changes.notice(source.skins[0].name))
    owned = None
    if isinstance(client, str):
        owned = connect(client)
        client = owned.client
    try:
        attempts = {tuple(c): 0 for c in chunks}
        todo = list(chunks)
        while todo:
            results = _run(job, todo, output, skip_existing, client, gpus_per_task, manifest, on_progress, neighbours)
            todo = []
            for frames_of_chunk, result in results:
                manifest.frames.update(result["rows"])
                manifest.skipped.extend(result["skipped"])
                failed = result["failed"]
                for frame in failed:
                    manifest.failed[frame] = failed[frame]
                key = tuple(frames_of_chunk)
                if failed and attempts.get(key, 0) < retries:
                    retry = sorted(failed)
                    attempts[tuple(retry)] = attempts.get(key, 0) + 1
                    manifest.retried += 1
                    for frame in retry:
                        manifest.failed.pop(frame, None)
                    todo.append(retry)
    finally:
        if owned is not None:
            owned.close()
    if usd and not manifest.failed:
        write_clip_stage(output, chunks, source.fps)
    manifest.seconds = time.perf_counter() - start
    return manifest


def _run(job, chunks, output, skip_existing, client, gpus_per_task, manifest, on_progress, neighbours=None):
    """Run chunks and return ``[(frames, result)]``; a chunk that raised counts all its frames failed."""
    done = []

    def around(frames):  # the chunk's frames' neighbours in the run (velocities), small enough to send
        return None if neighbours is None else {f: neighbours[f] for f in frames}

    if client is None:
        for frames in chunks:
            try:
                result = render_chunk(job, frames, output, skip_existing, around(frames))
            except Exception as error:  # a bad input fails the chunk, reported with its frames
                result = {"rows": {}, "skipped": [], "failed": dict.fromkeys(frames, str(error))}
            done.append((frames, result))
            if on_progress is not None:
                on_progress(len(frames))
        return done
    from dask.distributed import as_completed

    options = {"resources": {"GPU": gpus_per_task}} if gpus_per_task else {}
    futures = {
        client.submit(render_chunk, job, frames, output, skip_existing, around(frames), pure=False, **options): frames
        for frames in chunks
    }
    for future in as_completed(futures):
        frames = futures[future]
        try:
            result = future.result()
        except Exception as error:  # the task raised (or its workers kept dying): its frames failed
            result = {"rows": {}, "skipped": [], "failed": dict.fromkeys(frames, f"{type(error).__name__}: {error}")}
        done.append((frames, result))
        if on_progress is not None:
            on_progress(len(frames))
    return done
