"""Capture and pose files, and the atomic writes every writer of the package goes through.

- Capture file: ``.json`` with Houdini's attribute names as keys (``pCapt`` a list of per-point lists), or
  ``.npz`` with the same names as arrays. Both round-trip exactly: JSON floats are written with Python's
  shortest round-trip repr, and float32 values survive the float64 detour unchanged.
- Pose file: ``{"xforms": {"<pCaptPath entry>": [16 numbers]}, "object_xform": [16]?}``, or a sequence
  ``{"frames": {"1": {...}, "2": {...}}}`` keyed by frame number.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from .capture import Capture
from .checks import finite_array, finite_number
from .errors import CaptureError, FileFormatError, RigError, UsageError

__all__ = [
    "Pose",
    "atomic_path",
    "atomic_write",
    "load_capture",
    "load_pose",
    "load_pose_frames",
    "save_capture",
    "save_pose",
]

_CAPTURE_KEYS = ("pCapt", "pCaptPath", "pCaptData", "pCaptSkelRoot", "pCaptFrame", "pCaptAlpha")
_FORMAT_TAG = "warp_skin.capture"


def _umask() -> int:
    """The process's umask, read without changing it (``os.umask`` sets it, racing other threads)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except OSError:
        pass
    return 0o022


@contextlib.contextmanager
def atomic_path(path):
    """A temporary file beside ``path`` to write to, renamed over ``path`` only when the block succeeds.

    A failed or interrupted write leaves neither a partial file nor a clobbered old one. The temporary
    name is short (any name legal for ``path`` works) and keeps ``path``'s suffix (USD picks its format
    by it); the file ends with the permissions a plain ``open(path, "w")`` would give.

    Raises:
        FileFormatError: the folder does not exist.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise FileFormatError(f"{path}: folder {folder} does not exist")
    handle, temporary = tempfile.mkstemp(prefix=".ws", suffix=f".tmp{path.suffix[:16]}", dir=folder)
    os.close(handle)
    try:
        yield Path(temporary)
        os.chmod(temporary, 0o666 & ~_umask())
        os.replace(temporary, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temporary)
        raise


@contextlib.contextmanager
def atomic_write(path, mode: str = "wb"):
    """Write through a stream on a temporary file, renamed over ``path`` on success (see :func:`atomic_path`)."""
    with atomic_path(path) as temporary, open(temporary, mode) as stream:
        yield stream


def _suffix(path) -> str:
    return Path(path).suffix.lower()


def save_capture(capture: Capture, path) -> None:
    """Write a capture as ``.json`` (attribute names as keys) or ``.npz``, atomically."""
    attributes = capture.to_attributes()
    suffix = _suffix(path)
    if suffix == ".json":
        document = {"format": _FORMAT_TAG, **_jsonable(attributes)}
        with atomic_write(path, "w") as stream:
            json.dump(document, stream, separators=(",", ":"))
            stream.write("\n")
    elif suffix == ".npz":
        arrays = {
            name: np.asarray(value, dtype=np.str_ if name in ("pCaptPath", "pCaptSkelRoot") else None)
            for name, value in attributes.items()
        }
        with atomic_write(path, "wb") as stream:
            np.savez_compressed(stream, **arrays)
    else:
        raise FileFormatError(f"{path}: capture files are .json or .npz, not {suffix or 'no extension'!r}")


def _jsonable(attributes: dict) -> dict:
    out = {}
    for name, value in attributes.items():
        if isinstance(value, np.ndarray):
            out[name] = value.astype(np.float64).tolist()
        else:
            out[name] = value
    return out


def load_capture(path) -> Capture:
    """Read a capture: a ``.json`` or ``.npz`` capture file, or a Houdini geometry file's ``boneCapture``
    (``.geo``, ``.bgeo``, ``.bgeo.sc``); a CaptureError names the file and what is wrong."""
    from .houdini import is_houdini_path

    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such capture file")
    if is_houdini_path(path):
        from .mesh import load_mesh

        capture = load_mesh(path).capture
        if capture is None:
            raise CaptureError(f"{path}: has no capture (no boneCapture point attribute)")
        return capture
    suffix = _suffix(path)
    try:
        if suffix == ".json":
            attributes = _read_json(path)
        elif suffix == ".npz":
            attributes = _read_npz(path)
        else:
            raise FileFormatError(f"{path}: capture files are .json or .npz, not {suffix or 'no extension'!r}")
        missing = [key for key in ("pCapt", "pCaptPath", "pCaptData") if key not in attributes]
        if missing:
            raise CaptureError(f"{path}: not a capture file (no {', '.join(missing)})")
        extra = {k: v for k, v in attributes.items() if k not in _CAPTURE_KEYS and k != "format"}
        return Capture.from_attributes(
            pCapt=attributes["pCapt"],
            pCaptPath=attributes["pCaptPath"],
            pCaptData=attributes["pCaptData"],
            pCaptSkelRoot=attributes.get("pCaptSkelRoot", ""),
            pCaptFrame=attributes.get("pCaptFrame"),
            pCaptAlpha=attributes.get("pCaptAlpha"),
            **extra,
        )
    except CaptureError as error:
        message = str(error)
        raise type(error)(message if message.startswith(str(path)) else f"{path}: {message}") from None


def read_json_document(path) -> object:
    """A JSON file's document; a FileFormatError names the file when it is missing, not JSON or nested
    too deeply."""
    try:
        with open(path, encoding="utf-8") as stream:
            return json.load(stream)
    except FileNotFoundError:
        raise FileFormatError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise FileFormatError(f"{path}: not valid JSON (truncated or foreign file?): {error}") from None
    except RecursionError:
        raise FileFormatError(f"{path}: JSON nested too deeply") from None


def _read_json(path: Path) -> dict:
    document = read_json_document(path)
    if not isinstance(document, dict):
        raise FileFormatError(f"{path}: not a capture file (expected a JSON object of attributes)")
    pCapt = document.get("pCapt")
    if pCapt is not None and not isinstance(pCapt, list):
        raise CaptureError(f"{path}: pCapt must be a list of per-point lists")
    return document


def _read_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as archive:
            attributes = {name: archive[name] for name in archive.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as error:
        raise FileFormatError(f"{path}: not a readable .npz (truncated or foreign file?): {error}") from None
    if "pCaptSkelRoot" in attributes:
        attributes["pCaptSkelRoot"] = str(attributes["pCaptSkelRoot"])
    if "pCaptPath" in attributes:
        attributes["pCaptPath"] = [str(entry) for entry in np.atleast_1d(attributes["pCaptPath"])]
    if "pCaptFrame" in attributes:
        attributes["pCaptFrame"] = float(attributes["pCaptFrame"])
    return attributes


# --- poses ----------------------------------------------------------------------------------------
class Pose(dict):
    """One pose: ``{"xforms": {path: 4x4}, "object_xform": 4x4 or None}`` as numpy arrays."""

    @property
    def xforms(self) -> dict[str, np.ndarray]:
        return self["xforms"]

    @property
    def object_xform(self) -> np.ndarray | None:
        return self.get("object_xform")


def _matrix(path, where: str, values) -> np.ndarray:
    array = finite_array(f"{path}: {where}", values, error=RigError).reshape(-1)
    if array.size != 16:
        raise RigError(f"{path}: {where}: expected 16 numbers, got {array.size}")
    return array.reshape(4, 4)


def _pose_from(path, where: str, document) -> Pose:
    if not isinstance(document, dict) or not isinstance(document.get("xforms"), dict):
        raise RigError(f'{path}: {where}: expected an object with "xforms": {{region path: 16 numbers}}')
    xforms = {str(name): _matrix(path, f"{where}xforms[{name!r}]", value) for name, value in document["xforms"].items()}
    object_xform = document.get("object_xform")
    return Pose(
        xforms=xforms,
        object_xform=None if object_xform is None else _matrix(path, f"{where}object_xform", object_xform),
    )


def _read_pose_document(path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileFormatError(f"{path}: no such pose file")
    try:
        with open(path, encoding="utf-8") as stream:
            return json.load(stream)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise FileFormatError(f"{path}: not valid JSON: {error}") from None
    except RecursionError:
        raise FileFormatError(f"{path}: JSON nested too deeply") from None


def load_pose_frames(path) -> dict[float, Pose]:
    """All poses of a pose file, keyed by frame (a single-pose file is frame 1)."""
    document = _read_pose_document(path)
    if isinstance(document, dict) and "frames" in document:
        frames = document["frames"]
        if not isinstance(frames, dict | list):
            raise RigError(f"{path}: frames: expected {{frame: pose}} or a list of poses, got {frames!r:.60}")
        items = frames.items() if isinstance(frames, dict) else enumerate(frames, start=1)
        poses = {}
        for key, value in items:
            frame = finite_number(f"{path}: frames: key {key!r}", key, error=RigError)
            poses[frame] = _pose_from(path, f"frame {key}: ", value)
        if not poses:
            raise RigError(f"{path}: frames: no frames")
        return dict(sorted(poses.items()))
    return {1.0: _pose_from(path, "", document)}


def load_pose(path, frame: float | None = None, capture: Capture | None = None) -> Pose:
    """One pose: a pose file's only pose, or ``frame`` of a sequence; or a KineFX skeleton (a Houdini
    geometry file of joints), whose joints are matched to ``capture``'s regions by name."""
    from .houdini import is_houdini_path, load_skeleton_pose

    if is_houdini_path(path):
        if capture is None:
            raise UsageError(f"{path}: a skeleton pose needs the capture whose regions its joints name")
        return Pose(xforms=dict(zip(capture.paths, load_skeleton_pose(path, capture), strict=True)), object_xform=None)
    poses = load_pose_frames(path)
    if frame is None:
        if len(poses) > 1:
            raise RigError(f"{path}: holds {len(poses)} frames; say which one")
        return next(iter(poses.values()))
    if float(frame) not in poses:
        raise RigError(f"{path}: no frame {frame:g} (frames {min(poses):g} to {max(poses):g})")
    return poses[float(frame)]


def save_pose(path, xforms: dict, object_xform=None, frames: dict | None = None) -> None:
    """Write a pose file: one pose (``xforms``, ``object_xform``) or a sequence ``frames={frame: Pose}``."""

    def one(pose_xforms, pose_object):
        document = {
            "xforms": {name: np.asarray(m, dtype=np.float64).reshape(-1).tolist() for name, m in pose_xforms.items()}
        }
        if pose_object is not None:
            document["object_xform"] = np.asarray(pose_object, dtype=np.float64).reshape(-1).tolist()
        return document

    if frames is not None:
        document = {"frames": {f"{frame:g}": one(p["xforms"], p.get("object_xform")) for frame, p in frames.items()}}
    else:
        document = one(xforms, object_xform)
    with atomic_write(path, "w") as stream:
        json.dump(document, stream)
        stream.write("\n")
