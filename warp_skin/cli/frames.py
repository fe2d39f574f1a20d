"""The frames of a run: the output checked (through the writer table), the frames deformed and written
with progress, and the summary line.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..formats import suffix_of
from ..pipeline.animation import expand_frame_tokens, has_frame_token
from .options import _progress_every

__all__ = ["usd_memory_notice"]


def _mesh_output(path: str, inputs: list, frame_count: int, chunked: bool = False) -> Path:
    """The output pattern, checked: a known format, a frame token for many frames, not onto an input."""
    from ..pipeline.writers import WRITERS, output_suffixes

    output = Path(path)
    suffix = suffix_of(output, WRITERS)
    if suffix is None:
        raise UsageError(f"-o {path}: the output must end in {output_suffixes()}")
    writer = WRITERS[suffix]
    writer.check()  # a missing extra refused before any frame is deformed
    if chunked and not writer.chunked:
        raise UsageError(
            f"-o {path}: an {writer.name} is one file written in order; chunked runs write a file a frame "
            "or a USD cache (leave out --chunk/--scheduler/--manifest/--skip-existing/--retries)"
        )
    if not writer.sequence and frame_count > 1 and not has_frame_token(path):
        raise UsageError(f"-o {path}: {frame_count} frames need $F or $F4 in the output name (or a .usd/.abc file)")
    for name in inputs:
        if name and Path(name).exists() and not has_frame_token(path) and output.resolve() == Path(name).resolve():
            raise UsageError(f"-o {path}: is an input of this command; write somewhere else")
    return output


def _one_file(path) -> bool:
    """Whether the output's writer puts every frame in one file (USD, Alembic)."""
    from ..pipeline.writers import WRITERS

    suffix = suffix_of(path, WRITERS)
    return suffix is not None and WRITERS[suffix].sequence


def _check_frame_names(output: Path, frames: list) -> None:
    """Refuse a pattern that gives two frames one file (``$F4`` with fractional frames): one would
    overwrite the other."""
    if _one_file(output):
        return
    seen: dict = {}
    for frame in frames:
        name = expand_frame_tokens(str(output), frame)
        if name in seen:
            raise UsageError(f"-o {output}: frames {seen[name]:g} and {frame:g} both write {name} (use $FF)")
        seen[name] = frame


USD_HELD_NOTICE_BYTES = 2 << 30
"""A single-file USD cache holding more point samples than this gets a notice before the run starts."""


def usd_memory_notice(output: Path, point_count: int, frame_count: int, normals: bool) -> str | None:
    """The line said before a long single-file USD cache: usd-core keeps a layer's every sample in memory
    until the layer is saved, so such a run holds the whole sequence; ``--chunk`` writes value clips."""
    from ..pipeline.writers import writer_for

    if not writer_for(output).value_clips:
        return None
    held = point_count * frame_count * 12 * (2 if normals else 1)
    if held <= USD_HELD_NOTICE_BYTES:
        return None
    return (
        f"notice: {output} holds every sample in memory until usd-core saves it (about {held / 2**30:.1f} GiB "
        "of points here); --chunk N writes the frames as value clips a manifest stage joins instead"
    )


def _run_frames(source, frames: list, output: Path, job, args) -> int:
    """Deform and write a job's frames from its source (:func:`warp_skin.pipeline.job.open_source`) in
    this process: the one path every frame-producing command takes outside chunked runs."""
    from ..pipeline.animation import animate_frames, combined_mesh, weight_colors, write_frames
    from ..pipeline.job import deform_options
    from ..pipeline.writers import writer_for

    mesh = combined_mesh(source.skins)
    notice = usd_memory_notice(output, mesh.point_count, len(frames), mesh.normals is not None)
    if notice is not None:
        print(f"warp-skin: {notice}", flush=True)
    colors = None
    if job.color:
        if output.suffix.lower() != ".ply":
            raise UsageError(f"--color writes PLY vertex colours: -o {output} is not a .ply")
        colors = np.concatenate([weight_colors(skin.capture) for skin in source.skins])
    from ..pipeline.animation import houdini_attribute_changes

    changes = houdini_attribute_changes(source.skins) if job.houdini_attributes else None
    # A frame a file: its arrays are reused once written (with_velocities keeps frames past that).
    reuse = None if job.velocities else writer_for(output).frames_held
    frame_iter = animate_frames(source, frames, reuse_buffers=reuse, **deform_options(job, source))
    if job.velocities:
        from ..pipeline.animation import with_velocities

        frame_iter = with_velocities(frame_iter, source.fps)
    progress = _Progress(len(frames), _progress_every(args))
    # Warp compiles the kernels on a first run (later runs load them from its cache); say so on a
    # terminal if the first frame is slow to come.
    notice = threading.Timer(
        2.0,
        lambda: print("warp-skin: compiling Warp kernels (first run only; cached afterwards)...", file=sys.stderr),
    )
    if sys.stderr.isatty():
        notice.start()

    def frame_written(frame) -> None:
        notice.cancel()
        progress.update(1)

    try:
        written = write_frames(
            output,
            mesh,
            frame_iter,
            fps=source.fps,
            colors=colors,
            on_frame=frame_written,
            capture_form=job.capture_form,
            frame_numbers=frames,
        )
    finally:
        notice.cancel()
        progress.close()
    _print_written(written, frames, progress.rate() if len(frames) > 1 else "")
    for line in getattr(getattr(source, "scene", None), "notices", ()):  # a USD stage read leniently
        print(f"warp-skin: notice: {line}")
    if changes is not None and changes.notice(source.skins[0].name):  # after the run: stderr is for errors
        print(f"warp-skin: {changes.notice(source.skins[0].name)}")
    return 0


class _Progress:
    """Frames done on a long run, with frames/s: a tqdm bar on a terminal; in log mode (stderr not a
    terminal: a farm job's log, a pipe) one line every ``every`` seconds (0: none), on stderr as a bar
    would be, so that stdout keeps only the run's summary."""

    def __init__(self, total: int | None, every: float, desc: str = "warp-skin"):
        self.total, self.every, self.done = total, every, 0
        self.start = self.last = time.perf_counter()
        self.bar = None
        if sys.stderr.isatty() and (total is None or total > 1):
            from tqdm import tqdm

            self.bar = tqdm(total=total, unit="frame", desc=desc, leave=False)

    def update(self, count: int = 1, total: int | None = None) -> None:
        self.done += count
        if total is not None:
            self.total = total
        if self.bar is not None:
            self.bar.total = self.total
            self.bar.update(count)
            return
        now = time.perf_counter()
        if self.every > 0 and now - self.last >= self.every:
            self.last = now
            rate = self.done / (now - self.start)
            left = f", about {(self.total - self.done) / rate:.0f} s left" if self.total and rate > 0 else ""
            of = f"/{self.total}" if self.total else ""
            print(f"warp-skin: {self.done}{of} frames, {rate:.1f} frames/s{left}", file=sys.stderr, flush=True)

    def rate(self) -> str:
        """`` in 2.1 s (22.9 frames/s)``: the run so far, for its summary line."""
        seconds = time.perf_counter() - self.start
        return f" in {seconds:.1f} s ({self.done / seconds if seconds > 0 else 0.0:.1f} frames/s)"

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _print_written(written: list[Path], frames: list[float], rate: str = "") -> None:
    if len(written) == 1 and len(frames) == 1:
        print(f"warp-skin: wrote {written[0]}")
    elif len(written) == 1:
        print(f"warp-skin: wrote {len(frames)} frames ({frames[0]:g}-{frames[-1]:g}) to {written[0]}{rate}")
    else:
        span = f"{frames[0]:g}-{frames[-1]:g}"
        print(f"warp-skin: wrote {len(written)} frames ({span}) {written[0]} .. {written[-1]}{rate}")
