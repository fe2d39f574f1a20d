"""Capture and pose files, and the atomic writes every writer of the package goes through.

- Capture file: ``.json`` with Houdini's attribute names as keys (``pCapt`` a list of per-point lists), or
  ``.npz`` with the same names as arrays. Both round-trip exactly: JSON floats are written with Python's
  shortest round-trip repr, and float32 values survive the float64 detour unchanged.
- Pose file: ``{"xforms": {"<pCaptPath entry>": [16 numbers]}, "object_xform": [16]?}``, or a sequence
  ``{"frames": {"1": {...}, "2": {...}}}`` keyed by frame number.
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, atomic_write, input_file, read_json_document
from ..errors import CaptureError, FileFormatError, RigError, UsageError, WarpSkinError
from ..formats import is_houdini_path
from ..model.capture import Capture
from ..model.checks import FLOAT32_MAX, finite_array, finite_number

__all__ = [
    "Pose",
    "atomic_path",
    "atomic_write",
    "load_capture",
    "load_pose",
    "load_pose_frames",
    "read_point_group",
    "save_capture",
    "save_pose",
]

_CAPTURE_KEYS = ("pCapt", "pCaptPath", "pCaptData", "pCaptSkelRoot", "pCaptFrame", "pCaptAlpha")
_FORMAT_TAG = "warp_skin.capture"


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
    path = input_file(path, "capture file")
    if is_houdini_path(path):
        from .houdini import read_capture

        capture = read_capture(path)  # the capture alone: no faces needed (any primitive kind)
        if capture is None:
            raise CaptureError(f"{path}: has no capture (no boneCapture, nor boneCapture_index/_data)")
        return capture
    suffix = _suffix(path)
    attributes = None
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
    except WarpSkinError as error:
        complete = attributes is not None and all(key in attributes for key in ("pCapt", "pCaptPath", "pCaptData"))
        fault = json_capture_fault(attributes) if suffix == ".json" and complete else None
        if fault is not None:  # the JSON path of the first value at fault says more than numpy's message
            raise CaptureError(f"{path}: {fault}") from None
        message = str(error)
        raise type(error)(message if message.startswith(str(path)) else f"{path}: {message}") from None


def _number_fault(where: str, value) -> str | None:
    """Why ``value`` is not a JSON number warp_skin can use (float32's range), or None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"{where}: expected a number, got {json.dumps(value)[:40]}"
    if not (math.isfinite(value) and abs(value) <= FLOAT32_MAX):
        return f"{where}: {value!r} is not a finite number within float32's range"
    return None


def _numbers_fault(where: str, values, width: int | None = None) -> str | None:
    """The first fault in a JSON list of numbers (``where[i]``), or None."""
    if not isinstance(values, list):
        return f"{where}: expected a list of numbers, got {json.dumps(values)[:40]}"
    if width is not None and len(values) % width:
        return f"{where}: {len(values)} values; expected a multiple of {width}"
    for i, value in enumerate(values):
        fault = _number_fault(f"{where}[{i}]", value)
        if fault:
            return fault
    return None


def json_capture_fault(document: dict) -> str | None:
    """The first value of a capture JSON document that is not what its attribute holds, named by its JSON
    path (``pCapt[3][1]: expected a number, got "a"``); None when the types are right.

    Walked only after a document failed to convert (so a good file pays nothing for it): the layout is
    ``pCapt``, a list of per-point lists of (region, weight) pairs; ``pCaptPath``, strings; ``pCaptData``,
    20 numbers a region (flat, or a list a region); ``pCaptAlpha``, a number a point; ``pCaptFrame``, a
    number; ``pCaptSkelRoot``, a string.
    """
    rows = document.get("pCapt")
    if not isinstance(rows, list):
        return f"pCapt: expected a list of per-point lists, got {json.dumps(rows)[:40]}"
    for i, row in enumerate(rows):
        if not isinstance(row, list):
            return f"pCapt[{i}]: expected a list of (region, weight) pairs, got {json.dumps(row)[:40]}"
        fault = _numbers_fault(f"pCapt[{i}]", row, width=2)
        if fault:
            return fault
        for j in range(0, len(row), 2):
            if row[j] != int(row[j]) or row[j] < -1:
                return f"pCapt[{i}][{j}]: region {row[j]!r} is not a region number (or -1)"
    paths = document.get("pCaptPath")
    if not isinstance(paths, list):
        return f"pCaptPath: expected a list of strings, got {json.dumps(paths)[:40]}"
    for i, entry in enumerate(paths):
        if not isinstance(entry, str):
            return f"pCaptPath[{i}]: expected a string, got {json.dumps(entry)[:40]}"
    data = document.get("pCaptData")
    if isinstance(data, list) and data and all(isinstance(block, list) for block in data):
        for r, block in enumerate(data):
            fault = _numbers_fault(f"pCaptData[{r}]", block) or (
                None if len(block) == 20 else f"pCaptData[{r}]: {len(block)} values; a region has 20"
            )
            if fault:
                return fault
    else:
        fault = _numbers_fault("pCaptData", data, width=20)
        if fault:
            return fault
    if document.get("pCaptAlpha") is not None:
        fault = _numbers_fault("pCaptAlpha", document["pCaptAlpha"])
        if fault:
            return fault
    if document.get("pCaptFrame") is not None:
        fault = _number_fault("pCaptFrame", document["pCaptFrame"])
        if fault:
            return fault
    if not isinstance(document.get("pCaptSkelRoot", ""), str):
        return f"pCaptSkelRoot: expected a string, got {json.dumps(document['pCaptSkelRoot'])[:40]}"
    return None


def _read_json(path: Path) -> dict:
    literals: list = []
    document = read_json_document(path, literals=literals)
    if not isinstance(document, dict):
        raise FileFormatError(f"{path}: not a capture file (expected a JSON object of attributes)")
    if literals[0]:  # a true/false/null somewhere: find it by its JSON path before numpy reads it as a number
        fault = json_capture_fault(document)
        if fault is not None:
            raise CaptureError(fault)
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
        frame = attributes["pCaptFrame"]
        if frame.size != 1 or frame.dtype.kind not in "iuf" or not np.isfinite(frame.astype(np.float64)).all():
            raise CaptureError(f"{path}: pCaptFrame: {frame.tolist()!r} is not one finite number")
        attributes["pCaptFrame"] = float(frame.reshape(-1)[0])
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
    path = input_file(path, "pose file")
    return read_json_document(path)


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
    text = json.dumps(document)  # one string: json's C encoder (json.dump's chunks are Python's)
    with atomic_write(path, "w") as stream:
        stream.write(text + "\n")


def read_point_group(text: str, point_count: int, *, name: str = "group") -> np.ndarray:
    """shape [count] int64: a group's point numbers, from ranges like ``0-99 200`` or a file of point
    numbers (whitespace, comma or a JSON list), each checked against ``point_count``.

    Raises:
        UsageError: named by ``name``: not numbers, a range that runs backwards, a point out of range.
    """
    path = Path(text)
    if not text.strip():
        raise UsageError(f"{name}: empty (point numbers, ranges like 0-99, or a file of them)")
    if path.is_file():
        try:
            content = path.read_text(encoding="utf-8")
        except UnicodeDecodeError:
            raise UsageError(f"{name}: {path} is not a text file of point numbers (not UTF-8)") from None
        try:
            values = json.loads(content)
        except (json.JSONDecodeError, ValueError, RecursionError):
            values = None
        if isinstance(values, list):
            for value in values:
                if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                    raise UsageError(f"{name}: {path}: {value!r} is not a point number (a whole number, 0 or more)")
                if value >= point_count:
                    raise UsageError(f"{name}: {path}: point {value} is out of range for {point_count} points")
            return np.asarray(values, dtype=np.int64)
        text = content
    numbers = []
    for token in re.split(r"[\s,]+", text.strip()):
        if not token:
            continue
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", token)
        if not match or len(token) > 40:
            raise UsageError(f"{name}: {token[:40]!r} is neither a point number, a range like 0-99, nor a file")
        first = int(match.group(1))
        last = int(match.group(2)) if match.group(2) else first
        if last < first:
            raise UsageError(f"{name}: range {token!r} runs backwards")
        if last >= point_count:  # before the range is built: 0-100000000000 must not fill the memory
            raise UsageError(f"{name}: point {last} is out of range for {point_count} points")
        numbers.extend(range(first, last + 1))
    array = np.asarray(numbers, dtype=np.int64)
    if array.size and array.max() >= point_count:
        raise UsageError(f"{name}: point {int(array.max())} is out of range for {point_count} points")
    return array
