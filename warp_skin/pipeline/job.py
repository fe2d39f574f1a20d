"""A run described once: :class:`AnimateJob` (the inputs as files, and the deformation's options),
:func:`open_source` (the one way a job's inputs become a source) and :func:`deform_options` (the one way
its options become :func:`~warp_skin.pipeline.animation.animate_frames`'s). Every path takes a job through
these: ``warp-skin deform`` and ``animate`` in process, chunked runs in this process and a Dask worker's
chunk.
"""

from __future__ import annotations

import dataclasses
import hashlib
import threading
from dataclasses import asdict, dataclass
from pathlib import Path

from ..errors import UsageError

__all__ = ["AnimateJob", "deform_options", "open_source", "resolved"]


@dataclass(frozen=True)
class AnimateJob:
    """What to deform, as files (small enough to send to every worker), and how.

    Inputs: ``mesh`` + ``rig`` or ``mesh`` + ``poses``, with ``capture`` (default the mesh file's own, a
    Houdini file's ``boneCapture``); or ``gltf`` + ``clip`` (one of its clips); or ``usd``, a UsdSkel stage with its own
    animation. ``poses`` is a pose file (one pose or a sequence), a KineFX skeleton file, or a ``$F``
    pattern of skeleton files read at ``pose_frames``. ``shapes`` / ``shape_targets`` give a mesh's blend
    shapes (a shapes file; ``(name, target mesh)`` pairs).

    Options: those of :func:`~warp_skin.pipeline.animation.animate_frames`; ``group`` and ``pinned`` are
    point numbers or a group's text (ranges like ``0-99 200``, or a file of point numbers), resolved
    against the source's points by :func:`deform_options`; ``fps`` None is the source's own (a rig's, 24
    for glTF and pose files, a stage's); ``houdini_attributes`` deforms a Houdini skin's other point and
    vertex attributes (for Houdini outputs); ``color`` writes the weights as PLY vertex colours;
    ``capture_form`` is :func:`warp_skin.save_mesh`'s, for Houdini outputs.
    """

    mesh: str | None = None
    capture: str | None = None
    rig: str | None = None
    poses: str | None = None
    pose_frames: tuple | None = None
    gltf: str | None = None
    usd: str | None = None
    clip: str | None = None
    fps: float | None = None
    method: str = "linear"
    normalize: bool = True
    group: str | tuple | None = None
    blend: str | None = None
    normals: bool = True
    batch: int = 8
    device: str | None = "cpu"
    threads: int | None = None
    color: bool = False
    smooth_iterations: int = 10
    smooth_step: float = 0.5
    pinned: str | tuple | None = None
    shapes: str | None = None
    shape_targets: tuple | None = None
    shape_weights: tuple | None = None
    velocities: bool = False
    capture_form: str | None = None
    houdini_attributes: bool = False

    def files(self) -> list[str]:
        """The job's input files (a skeleton pattern's frames included), whose contents key its source."""
        from .animation import expand_frame_tokens, has_frame_token

        targets = [path for _, path in self.shape_targets or ()]
        poses = [self.poses] if self.poses else []
        if self.poses and has_frame_token(self.poses):
            poses = [expand_frame_tokens(self.poses, frame) for frame in self.pose_frames or ()]
        groups = [g for g in (self.group, self.pinned) if isinstance(g, str) and Path(g).is_file()]
        inputs = (self.mesh, self.capture, self.rig, *poses, self.gltf, self.usd, self.shapes, *targets, *groups)
        return [p for p in inputs if p]

    def check(self) -> None:
        """Refuse an incomplete job before anything is read or sent anywhere."""
        if [bool(self.gltf), bool(self.mesh), bool(self.usd)].count(True) != 1:
            raise UsageError("job: give one of a mesh (with a rig), a glTF asset (with a clip) or a USD stage")
        if self.mesh and bool(self.rig) == bool(self.poses):
            raise UsageError("job: a mesh needs a rig or a pose file (one of them)")
        for path in self.files():
            if not Path(path).is_file():
                raise UsageError(f"{path}: no such file")


_SOURCES: dict = {}
_SOURCES_LOCK = threading.Lock()


_FILE_DIGESTS: dict = {}  # (path, size, mtime) -> sha256: a chunk's open_source hashes no unchanged file again


def _file_digest(path: str) -> str:
    stat = Path(path).stat()
    key = (str(Path(path).resolve()), stat.st_size, stat.st_mtime_ns)
    if key not in _FILE_DIGESTS:
        digest = hashlib.sha256()
        with open(path, "rb") as stream:
            for block in iter(lambda: stream.read(1 << 20), b""):
                digest.update(block)
        _FILE_DIGESTS[key] = digest.hexdigest()
    return _FILE_DIGESTS[key]


def _content_key(job: AnimateJob) -> str:
    """The job's options and its files' contents, hashed (a file's hash kept while its size and
    modification time hold)."""
    digest = hashlib.sha256(repr(sorted(asdict(job).items())).encode())
    for path in job.files():
        digest.update(_file_digest(path).encode())
    return digest.hexdigest()


def open_source(job: AnimateJob):
    """The job's source, read once per process and content (files changed: read anew; one job's source
    kept at a time). The source's ``fps`` is the job's where it gives one."""
    job.check()
    key = _content_key(job)
    with _SOURCES_LOCK:
        if key not in _SOURCES:
            source = _read_source(job)
            if job.fps is not None:
                from ..model.checks import positive_number

                source.fps = float(positive_number("fps", job.fps, error=UsageError))
            _SOURCES.clear()
            _SOURCES[key] = source
        return _SOURCES[key]


def _read_source(job: AnimateJob):
    from .animation import GltfSource, PoseSequenceSource, RigSource, UsdSource

    if job.gltf:
        from ..io.gltf import load_gltf

        asset = load_gltf(job.gltf)
        if not job.clip:
            raise UsageError(f"clip: say which clip ({', '.join(asset.animations) or 'none'})")
        return GltfSource(asset, job.clip, 24.0 if job.fps is None else job.fps)
    if job.usd:
        from ..io.usd_scene import load_usd

        source = UsdSource(load_usd(job.usd))
        if not source.skins:
            raise UsageError(f"{job.usd}: no skinned prim with points to write ({', '.join(source.skipped)})")
        return source
    from ..io.files import load_capture
    from ..io.mesh import load_mesh
    from ..io.shape_files import shapes_of
    from ..model.rig import Rig

    mesh = load_mesh(job.mesh)
    capture = load_capture(job.capture) if job.capture else mesh.capture
    if capture is None:
        raise UsageError(f"capture: {job.mesh} carries no capture (no boneCapture); say which capture file")
    if job.rig:
        source = RigSource(mesh, capture, Rig.load(job.rig), name=f"rig {job.rig}")
    else:
        source = PoseSequenceSource(mesh, capture, _poses(job, capture), name=f"pose file {job.poses}")
    if job.shape_weights and not (job.shapes or job.shape_targets):
        raise UsageError("shape_weights: give the shapes too (a shapes file or shape targets)")
    skin = source.skins[0]
    skin.shapes = shapes_of(mesh.points, job.shapes, job.shape_targets) or skin.shapes
    return source


def _poses(job: AnimateJob, capture) -> dict:
    """The job's poses: a pose file's frames, one KineFX skeleton, or a pattern of them at ``pose_frames``."""
    from ..io.files import Pose, load_pose, load_pose_frames
    from ..io.houdini import is_houdini_path
    from .animation import expand_frame_tokens, has_frame_token

    if not is_houdini_path(job.poses):
        return load_pose_frames(job.poses)
    if not has_frame_token(job.poses):
        return {1.0: load_pose(job.poses, capture=capture)}
    if not job.pose_frames:
        raise UsageError(f"poses: {job.poses}: a skeleton sequence needs its frames (pose_frames)")
    poses = {}
    for frame in job.pose_frames:
        pose = load_pose(expand_frame_tokens(job.poses, frame), capture=capture)
        poses[float(frame)] = Pose(xforms=pose.xforms, object_xform=None)
    return poses


def _point_count(source) -> int:
    return sum(skin.mesh.point_count for skin in source.skins)


def resolved(job: AnimateJob, source) -> AnimateJob:
    """The job with its group and pinned points as point numbers of ``source`` (what a worker is sent:
    a group file read once, here)."""
    from ..io.files import read_point_group

    changes = {}
    for name in ("group", "pinned"):
        value = getattr(job, name)
        if isinstance(value, str):
            changes[name] = tuple(int(p) for p in read_point_group(value, _point_count(source), name=name))
    return dataclasses.replace(job, **changes) if changes else job


def deform_options(job: AnimateJob, source) -> dict:
    """The job's options as :func:`~warp_skin.pipeline.animation.animate_frames` takes them."""
    job = resolved(job, source)
    return dict(
        method=job.method,
        normalize=job.normalize,
        group=None if job.group is None else list(job.group),
        blend=job.blend if job.method == "blend" else None,
        normals=job.normals,
        batch=job.batch,
        device=job.device,
        threads=job.threads,
        smooth_iterations=job.smooth_iterations,
        smooth_step=job.smooth_step,
        pinned=None if job.pinned is None else list(job.pinned),
        shape_weights=None if job.shape_weights is None else dict(job.shape_weights),
        attributes=job.houdini_attributes,
    )
