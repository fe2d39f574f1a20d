"""Bones, capture regions and their animation: the rig model and its file, plain numpy.

Conventions, as Houdini's: row vectors, transforms compose child first (``world = local . parent_world``),
a bone points down its -Z axis and a child bone starts at its parent's tip, so a bone's world transform is
``local . T(0, 0, -parent_length) . parent_world``. A bone's local transform is scale-rotate-translate
(Houdini's ``srt``) with the rotate order ``rord`` (default ``xyz``: rotate about x first), degrees.

Capture regions (cregions) sit in their bone: ``region_world = region_local . bone_world`` with
``region_local = R(region r) . T(center)``. In region space the tube runs along Z from
``-bottom_height`` to ``+top_height``; "top" is the +Z end, toward the bone's root.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from ..atomic import atomic_write, input_file, read_json_document
from ..errors import CaptureError, RigError, WarpSkinError
from .capture import REGION_SHAPE_NAMES, resolve_region_path
from .checks import finite_array, finite_number, positive_number
from .xforms import ROTATE_ORDERS, euler_matrix, hermite, srt_matrix

__all__ = ["ROTATE_ORDERS", "Bone", "Channel", "Region", "Rig", "euler_matrix", "srt_matrix"]

PARMS = ("tx", "ty", "tz", "rx", "ry", "rz", "length")
INTERPOLATIONS = ("constant", "linear", "cubic")


def _object(where: str, value) -> dict:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise RigError(f"{where}: expected an object, got {value!r}")
    return value


def _parent(where: str, value) -> str | None:
    if value is not None and not isinstance(value, str):
        raise RigError(f"{where}.parent: expected a bone name or null, got {value!r}")
    return value


def _vec3(where: str, value, default) -> np.ndarray:
    array = finite_array(where, default if value is None else value, error=RigError).reshape(-1)
    if array.size != 3:
        raise RigError(f"{where}: expected 3 finite numbers, got {value!r}")
    return array


def _number(where: str, value, default: float) -> float:
    return float(default) if value is None else finite_number(where, value, error=RigError)


@dataclass
class Region:
    """A capture region (cregion): a Z-axis tube with ellipsoidal caps, in its bone's space."""

    center: np.ndarray
    r: np.ndarray
    top_height: float
    bottom_height: float
    top_cap: np.ndarray
    bottom_cap: np.ndarray
    max_weight: float = 1.0
    min_weight: float = 0.0

    def local_xform(self) -> np.ndarray:
        """The region's transform inside its bone: rotate, then move to the centre."""
        return srt_matrix(self.center, self.r)

    def shape_floats(self) -> np.ndarray:
        """``pCaptData`` 16..19, in the order of :data:`warp_skin.model.capture.REGION_SHAPE_NAMES`."""
        values = {
            "top_height": self.top_height,
            "bottom_height": self.bottom_height,
            "top_bottom_x_ratio": self.top_cap[0] / self.bottom_cap[0],
            # Houdini's tube runs along Y and calls this ratio z; ours runs along Z, so it is our y.
            "top_bottom_z_ratio": self.top_cap[1] / self.bottom_cap[1],
        }
        return np.array([values[name] for name in REGION_SHAPE_NAMES])

    def to_json(self) -> dict:
        return {
            "center": self.center.tolist(),
            "r": self.r.tolist(),
            "top_height": self.top_height,
            "bottom_height": self.bottom_height,
            "top_cap": self.top_cap.tolist(),
            "bottom_cap": self.bottom_cap.tolist(),
            "max_weight": self.max_weight,
            "min_weight": self.min_weight,
        }


@dataclass
class Channel:
    """Keys ``[frame, value]`` of one bone parameter, interpolated ``constant``, ``linear`` or ``cubic``."""

    bone: str
    parm: str
    frames: np.ndarray
    values: np.ndarray
    interpolation: str = "linear"

    def evaluate(self, frame: float) -> float:
        """The value at a (fractional) frame; held constant before the first and after the last key."""
        frames, values = self.frames, self.values
        if frame <= frames[0] or len(frames) == 1:
            return float(values[0])
        if frame >= frames[-1]:
            return float(values[-1])
        i = int(np.searchsorted(frames, frame, side="right")) - 1
        f0, f1, v0, v1 = frames[i], frames[i + 1], values[i], values[i + 1]
        u = (frame - f0) / (f1 - f0)
        if self.interpolation == "constant":
            return float(v0)
        if self.interpolation == "linear":
            return float(v0 + (v1 - v0) * u)

        # Cubic Hermite with Catmull-Rom slopes (per frame); the end keys take one-sided slopes.
        def slope(k: int) -> float:
            lo, hi = max(k - 1, 0), min(k + 1, len(frames) - 1)
            return (values[hi] - values[lo]) / (frames[hi] - frames[lo])

        return float(hermite(v0, slope(i) * (f1 - f0), v1, slope(i + 1) * (f1 - f0), u))


@dataclass
class Bone:
    """A bone: rest parameters, capture pose, regions. Points down -Z; children start at its tip."""

    name: str
    parent: str | None
    t: np.ndarray
    r: np.ndarray
    rord: str
    length: float
    capture_t: np.ndarray
    capture_r: np.ndarray
    capture_length: float
    regions: list[Region] = field(default_factory=list)


class Rig:
    """Bones with capture regions and animation channels, as a rig file describes them.

    Attributes:
        bones: in parent-before-child order.
        region_paths: ``"<bone>/cregion <i>"`` for every region, bones in file order.
        skel_root: ``pCaptSkelRoot`` for captures made from this rig.
        fps: frames per second of the channels.
    """

    def __init__(
        self, bones: list[Bone], channels: list[Channel] | None = None, skel_root: str = "/obj", fps: float = 24.0
    ):
        self.skel_root = skel_root
        self.fps = float(fps)
        names = [bone.name for bone in bones]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise RigError(f"rig: duplicate bone names {duplicates}")
        by_name = {bone.name: bone for bone in bones}
        for bone in bones:
            if bone.parent is not None and bone.parent not in by_name:
                raise RigError(f"rig: bone {bone.name!r} has unknown parent {bone.parent!r}")
        self.bones = self._parent_first(bones, by_name)
        self._file_order = [by_name[n] for n in names]
        self.channels = list(channels or [])
        for channel in self.channels:
            if channel.bone not in by_name:
                raise RigError(f"rig: channel for unknown bone {channel.bone!r}")
            if channel.parm not in PARMS:
                raise RigError(f"rig: channel {channel.bone}.{channel.parm}: unknown parm (one of {' '.join(PARMS)})")
        self._channels = {(c.bone, c.parm): c for c in self.channels}
        self.region_paths = [f"{bone.name}/cregion {i}" for bone in self._file_order for i in range(len(bone.regions))]
        self._region_owner = [(bone.name, region) for bone in self._file_order for region in bone.regions]

    @staticmethod
    def _parent_first(bones: list[Bone], by_name: dict[str, Bone]) -> list[Bone]:
        """The bones with every parent before its children, in file order otherwise; iterative, so a
        chain of any length (listed child first) needs no recursion. A parent cycle is an error."""
        ordered, done = [], set()
        for bone in bones:
            trail, seen = [], set()
            current = bone
            while current is not None and current.name not in done:
                if current.name in seen:
                    cycle = [b.name for b in trail[trail.index(current) :]] + [current.name]
                    raise RigError(f"rig: parent cycle {' -> '.join(cycle)}")
                seen.add(current.name)
                trail.append(current)
                current = by_name[current.parent] if current.parent is not None else None
            for member in reversed(trail):
                done.add(member.name)
                ordered.append(member)
        return ordered

    # --- evaluation -----------------------------------------------------------------------------
    @property
    def regions(self) -> list[Region]:
        return [region for _, region in self._region_owner]

    def frame_range(self) -> tuple[float, float]:
        """First and last key frame over all channels (1, 1 without animation)."""
        keys = [f for c in self.channels for f in (c.frames[0], c.frames[-1])]
        return (float(min(keys)), float(max(keys))) if keys else (1.0, 1.0)

    def _parms(self, bone: Bone, frame: float | None) -> tuple[np.ndarray, np.ndarray, float]:
        """(t, r, length) of a bone: its capture pose when frame is None, else the channels at frame."""
        if frame is None:
            return bone.capture_t, bone.capture_r, bone.capture_length
        values = {
            "tx": bone.t[0],
            "ty": bone.t[1],
            "tz": bone.t[2],
            "rx": bone.r[0],
            "ry": bone.r[1],
            "rz": bone.r[2],
            "length": bone.length,
        }
        for parm in PARMS:
            channel = self._channels.get((bone.name, parm))
            if channel is not None:
                values[parm] = channel.evaluate(frame)
        t = np.array([values["tx"], values["ty"], values["tz"]])
        r = np.array([values["rx"], values["ry"], values["rz"]])
        return t, r, float(values["length"])

    def bone_xforms(self, frame: float | None = None) -> dict[str, np.ndarray]:
        """World transform of every bone at a frame (None: the capture pose), row vectors."""
        worlds, lengths = {}, {}
        for bone in self.bones:
            t, r, length = self._parms(bone, frame)
            local = srt_matrix(t, r, bone.rord)
            if bone.parent is not None:
                tip = np.eye(4)
                tip[3, 2] = -lengths[bone.parent]
                local = local @ tip @ worlds[bone.parent]
            worlds[bone.name] = local
            lengths[bone.name] = length
        return worlds

    def region_xforms(self, frame: float | None = None) -> np.ndarray:
        """shape [region_count, 4, 4]: each region's world transform (region local . bone world)."""
        frame = None if frame is None else _number("frame", frame, 1.0)
        worlds = self.bone_xforms(frame)
        if not self._region_owner:
            return np.zeros((0, 4, 4))
        return np.stack([region.local_xform() @ worlds[name] for name, region in self._region_owner])

    def region_parents(self) -> list[int]:
        """Per region, the index of its bone's parent's first region (-1 for a root bone's, or a parent
        with no region): the hierarchy a KineFX skeleton of the regions draws."""
        first: dict[str, int] = {}
        for index, (bone_name, _) in enumerate(self._region_owner):
            first.setdefault(bone_name, index)
        bones = {bone.name: bone for bone in self.bones}
        parents = []
        for bone_name, _ in self._region_owner:
            parent = bones[bone_name].parent
            while parent is not None and parent not in first:
                parent = bones[parent].parent
            parents.append(first.get(parent, -1) if parent is not None else -1)
        return parents

    def rest_inverse(self, frame: float | None = None) -> np.ndarray:
        """shape [region_count, 4, 4]: world-to-rest matrices (``pCaptData`` 0..15) at the capture pose,
        or at a rest frame (``pCaptFrame``)."""
        return np.linalg.inv(self.region_xforms(frame))

    def region_full_paths(self) -> list[str]:
        """The region paths resolved against the rig's ``skel_root``: ``"/obj/upper/cregion 0"``."""
        return [resolve_region_path(self.skel_root or "/", path) for path in self.region_paths]

    def check_capture(self, capture, skin_path: str | None = None) -> None:
        """A capture made for another rig is refused: its regions, resolved against its ``pCaptSkelRoot``
        (relative roots against ``skin_path``), must be this rig's regions, in order. Without a way to
        resolve a relative root, the entries are compared as written."""
        ours = self.region_full_paths()
        try:
            theirs = capture.region_full_paths(skin_path)
        except CaptureError:
            ours, theirs = self.region_paths, list(capture.paths)
        if theirs != ours:
            missing = [p for p in theirs if p not in ours]
            detail = f"region {missing[0]!r} is not in the rig" if missing else "regions differ in order or count"
            raise RigError(f"the capture was made for another rig: {detail}")

    # --- files ----------------------------------------------------------------------------------
    @classmethod
    def load(cls, path) -> Rig:
        """Read a rig file; a RigError (FileFormatError for the file itself) names the file and the field."""
        path = input_file(path, "rig file")
        document = read_json_document(path)
        try:
            return cls.from_json(document)
        except WarpSkinError as error:
            raise type(error)(f"{path}: {error}") from None

    @classmethod
    def from_json(cls, document: dict) -> Rig:
        """A rig from its JSON document; a RigError names the JSON path at fault (``bones[3].t``)."""
        if not isinstance(document, dict) or not isinstance(document.get("bones"), list):
            raise RigError('not a rig file (expected {"bones": [...]})')
        bones = []
        for i, entry in enumerate(document["bones"]):
            where = f"bones[{i}]"
            if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
                raise RigError(f"{where}: a bone needs a name")
            t = _vec3(f"{where}.t", entry.get("t"), (0, 0, 0))
            r = _vec3(f"{where}.r", entry.get("r"), (0, 0, 0))
            length = _number(f"{where}.length", entry.get("length"), 1.0)
            rord = entry.get("rord", "xyz")
            if not isinstance(rord, str):
                raise RigError(f"{where}.rord: expected a rotate order such as 'xyz', got {rord!r}")
            euler_matrix((0, 0, 0), rord)
            capture = _object(f"{where}.capture", entry.get("capture"))
            regions_json = entry.get("regions")
            if regions_json is None:
                regions_json = [{}]
            if not isinstance(regions_json, list):
                raise RigError(f"{where}.regions: expected a list of regions, got {regions_json!r}")
            regions = [cls._region(f"{where}.regions[{j}]", reg, length) for j, reg in enumerate(regions_json)]
            bones.append(
                Bone(
                    name=entry["name"],
                    parent=_parent(where, entry.get("parent")),
                    t=t,
                    r=r,
                    rord=rord,
                    length=length,
                    capture_t=_vec3(f"{where}.capture.t", capture.get("t"), t),
                    capture_r=_vec3(f"{where}.capture.r", capture.get("r"), r),
                    capture_length=_number(f"{where}.capture.length", capture.get("length"), length),
                    regions=regions,
                )
            )
        channels_json = document.get("channels") or []
        if not isinstance(channels_json, list):
            raise RigError(f"channels: expected a list of channels, got {channels_json!r}")
        channels = []
        for i, entry in enumerate(channels_json):
            where = f"channels[{i}]"
            entry = _object(where, entry)
            keys = finite_array(f"{where}.keys", entry.get("keys", []), error=RigError)
            if keys.ndim != 2 or keys.shape[1] != 2 or len(keys) == 0:
                raise RigError(f"{where}: keys must be a list of [frame, value] pairs")
            if np.any(np.diff(keys[:, 0]) <= 0):
                raise RigError(f"{where}: key frames must increase")
            interpolation = entry.get("interpolation", "linear")
            if not isinstance(interpolation, str) or interpolation not in INTERPOLATIONS:
                raise RigError(f"{where}: interpolation {interpolation!r} is not one of {', '.join(INTERPOLATIONS)}")
            for field_name in ("bone", "parm"):
                if not isinstance(entry.get(field_name), str):
                    raise RigError(f"{where}.{field_name}: expected a string, got {entry.get(field_name)!r}")
            channels.append(
                Channel(
                    bone=entry["bone"],
                    parm=entry["parm"],
                    frames=keys[:, 0],
                    values=keys[:, 1],
                    interpolation=interpolation,
                )
            )
        skel_root = document.get("skel_root", "/obj")
        if not isinstance(skel_root, str):
            raise RigError(f"skel_root: expected a path, got {skel_root!r}")
        fps = positive_number("fps", _number("fps", document.get("fps"), 24.0), error=RigError)
        return cls(bones, channels, skel_root=skel_root, fps=fps)

    @staticmethod
    def _region(where: str, entry: dict, length: float) -> Region:
        if not isinstance(entry, dict):
            raise RigError(f"{where}: expected an object")
        cap = length / 4.0
        region = Region(
            center=_vec3(f"{where}.center", entry.get("center"), (0, 0, -length / 2.0)),
            r=_vec3(f"{where}.r", entry.get("r"), (0, 0, 0)),
            top_height=_number(f"{where}.top_height", entry.get("top_height"), length / 2.0),
            bottom_height=_number(f"{where}.bottom_height", entry.get("bottom_height"), length / 2.0),
            top_cap=_vec3(f"{where}.top_cap", entry.get("top_cap"), (cap, cap, cap)),
            bottom_cap=_vec3(f"{where}.bottom_cap", entry.get("bottom_cap"), (cap, cap, cap)),
            max_weight=_number(f"{where}.max_weight", entry.get("max_weight"), 1.0),
            min_weight=_number(f"{where}.min_weight", entry.get("min_weight"), 0.0),
        )
        if min(*region.top_cap, *region.bottom_cap) <= 0 or region.top_height < 0 or region.bottom_height < 0:
            raise RigError(f"{where}: cap radii must be positive and heights not negative")
        return region

    def to_json(self) -> dict:
        bones = []
        for bone in self._file_order:
            bones.append(
                {
                    "name": bone.name,
                    "parent": bone.parent,
                    "t": bone.t.tolist(),
                    "r": bone.r.tolist(),
                    "rord": bone.rord,
                    "length": bone.length,
                    "capture": {
                        "t": bone.capture_t.tolist(),
                        "r": bone.capture_r.tolist(),
                        "length": bone.capture_length,
                    },
                    "regions": [region.to_json() for region in bone.regions],
                }
            )
        channels = [
            {
                "bone": c.bone,
                "parm": c.parm,
                "keys": np.column_stack([c.frames, c.values]).tolist(),
                "interpolation": c.interpolation,
            }
            for c in self.channels
        ]
        return {"skel_root": self.skel_root, "fps": self.fps, "bones": bones, "channels": channels}

    def save(self, path) -> None:
        """Write the rig file atomically."""
        with atomic_write(path, "w") as stream:
            json.dump(self.to_json(), stream, indent=1)
            stream.write("\n")
