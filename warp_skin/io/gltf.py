"""glTF 2.0 skins and animations in, as Houdini capture attributes (the optional ``gltf`` extra, pygltflib).

A glTF skin is linear blend skinning with joints for regions: ``pCaptPath`` are the joints' node names
(made unique), ``pCaptData`` the inverse bind matrices, ``pCapt`` every ``JOINTS_n`` / ``WEIGHTS_n`` set.
glTF stores matrices column-major for column vectors; read row-major, the same 16 numbers are the transpose,
which is exactly the row-vector matrix warp_skin uses, so no element moves.

- Every skinned mesh primitive becomes one :class:`GltfMesh`: its points in accessor order, its
  triangles, normals and UVs, its capture. The skinned mesh node's own transform is ignored, as the glTF
  spec says; the joints' world transforms place it in the world, as a glTF viewer shows it.
- Node transforms are TRS (column vectors: ``T . R . S``; row vectors: ``S . R . T``) or a matrix.
- Animations: LINEAR (slerp on the short path for rotations), STEP and CUBICSPLINE samplers, clamped
  outside each sampler's keys, for translation, rotation, scale and morph-target ``weights``.
- Morph targets (POSITION and NORMAL deltas) become the primitive's :class:`~warp_skin.BlendShapes`
  (names from the mesh's ``extras.targetNames`` where given), applied before skinning as the glTF spec
  requires, with the node's (or else the mesh's) default ``weights`` and any animated ``weights``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import input_file
from ..errors import FileFormatError, RigError, UsageError, WarpSkinError, require
from ..model.capture import Capture, ordered_pairs
from ..model.checks import FLOAT32_MAX, finite_number
from ..model.xforms import hermite, slerps, trs_matrices
from .gltf_data import GltfData, check_required_extensions

__all__ = ["GltfAsset", "GltfMesh", "load_gltf"]

_WEIGHT_TOLERANCE = 2e-3


def _unique_names(names: list[str]) -> list[str]:
    """Names made unique the way a DCC would: repeats get ``_1``, ``_2``, ..."""
    seen: dict[str, int] = {}
    taken = set(names)
    out = []
    for name in names:
        if name not in seen:
            seen[name] = 0
            out.append(name)
            continue
        while True:
            seen[name] += 1
            candidate = f"{name}_{seen[name]}"
            if candidate not in taken:
                taken.add(candidate)
                out.append(candidate)
                break
    return out


@dataclass
class _Sampler:
    times: np.ndarray
    values: np.ndarray  # [keys, width], or [keys, 3, width] for CUBICSPLINE (in-tangent, value, out-tangent)
    interpolation: str
    path: str

    def evaluate(self, time: float) -> np.ndarray:
        """shape [width]: the sampler's value at ``time`` seconds (clamped to its keys)."""
        return self.evaluate_at(np.asarray([time], dtype=np.float64))[0]

    def evaluate_at(self, at: np.ndarray) -> np.ndarray:
        """shape [len(at), width]: the sampler's value at each time of ``at`` (seconds, shape [n])."""
        times, values = self.times, self.values
        cubic = self.interpolation == "CUBICSPLINE"
        keys = values[:, 1] if cubic else values
        if len(times) == 1:
            return self._finish(np.repeat(keys[:1], len(at), axis=0))
        i = np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 2)
        dt = times[i + 1] - times[i]
        # A zero interval (repeated key times) is only met by a time clamped below.
        u = np.divide(at - times[i], dt, out=np.zeros(len(at)), where=dt > 0)
        if self.interpolation == "STEP":
            out = self._finish(values[i])
        elif cubic:  # glTF's tangents are per second: scaled to the key interval
            d = dt[:, None]
            out = self._finish(
                hermite(values[i, 1], d * values[i, 2], values[i + 1, 1], d * values[i + 1, 0], u[:, None])
            )
        elif self.path == "rotation":
            out = slerps(values[i], values[i + 1], u)
        else:
            out = values[i] + u[:, None] * (values[i + 1] - values[i])
        out[at >= times[-1]] = self._finish(keys[-1])
        out[at <= times[0]] = self._finish(keys[0])
        return out

    def _finish(self, value):
        return value / np.linalg.norm(value, axis=-1, keepdims=True) if self.path == "rotation" else value


# --- the model ------------------------------------------------------------------------------------
@dataclass(eq=False)
class GltfMesh:
    """One mesh primitive of a glTF asset: skinned (its node has a skin), or rigid (its node's world
    transform moves it: a capture of one region, the node, weight 1, identity rest matrix).

    Attributes:
        name: ``"<mesh name>"``, with ``"/<primitive index>"`` when the mesh has several primitives.
        rest_points: shape [point_count, 3], the primitive's POSITION accessor, in order.
        faces: shape [triangle_count, 3].
        normals: shape [point_count, 3] or None; uvs: shape [point_count, 2] or None.
        tangents: shape [point_count, 4] (xyz + handedness w) or None: ``Deformer.deform_vectors(tangents,
            xforms, kind="tangent", normals=normals)`` deforms them.
        capture: the skin as Houdini capture attributes (regions = the skin's joints; a rigid mesh's one
            region is its own node).
        skinned: whether the node has a skin (False: a rigid, node-parented mesh).
        renormalized_points: how many points' weights did not sum to 1 and were renormalized.
        morph_targets: how many morph targets the primitive has.
        shapes: its morph targets as :class:`~warp_skin.BlendShapes`, or None.
        node: the mesh's node (whose ``weights`` channels animate the targets).
        default_shape_weights: shape [morph_targets], the node's (or mesh's) default weights.
    """

    name: str
    rest_points: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None
    uvs: np.ndarray | None
    capture: Capture
    joint_nodes: list[int]
    renormalized_points: int = 0
    morph_targets: int = 0
    tangents: np.ndarray | None = None
    shapes: object = None
    node: int = -1
    default_shape_weights: np.ndarray = field(default_factory=lambda: np.zeros(0))
    skinned: bool = True
    _asset: GltfAsset | None = field(default=None, repr=False)

    def shape_weights(self, animation: str | None = None, time: float = 0.0) -> np.ndarray | None:
        """shape [morph_targets]: the morph weights at ``time`` of a clip; None without morph targets."""
        if self.shapes is None:
            return None
        return self._asset.shape_weights(self.node, self.default_shape_weights, animation, time)

    def region_xforms(self, animation: str | None = None, time: float = 0.0) -> np.ndarray:
        """shape [joint_count, 4, 4]: the joints' world transforms (row vectors) at ``time`` seconds of a clip.

        ``animation=None`` is the nodes' own (rest) transforms.
        """
        worlds = self._asset.node_worlds(animation, time)
        return worlds[self.joint_nodes]

    def to_mesh(self):
        """This primitive as a :class:`warp_skin.Mesh` (for ``save_mesh``)."""
        from .mesh import Mesh

        return Mesh(
            points=self.rest_points,
            faces=self.faces,
            normals=self.normals,
            normal_points=None if self.normals is None else np.arange(len(self.rest_points)),
        )


class GltfAsset:
    """A loaded glTF file: its skinned meshes and animation clips."""

    def __init__(self, path: Path, gltf, reader: GltfData):
        self.path = path
        self._gltf = gltf
        self._reader = reader
        nodes = gltf.nodes or []
        self.node_names = _unique_names([node.name or f"node{i}" for i, node in enumerate(nodes)])
        self._parents = np.full(len(nodes), -1, dtype=np.int64)
        for i, node in enumerate(nodes):
            for child in node.children or []:
                if not isinstance(child, int) or not 0 <= child < len(nodes):
                    raise FileFormatError(f"{path}: nodes[{i}].children: node {child!r} does not exist")
                self._parents[child] = i
        self._order = self._topological_order()
        self._rest_trs = [self._node_trs(node) for node in nodes]
        for i, trs in enumerate(self._rest_trs):
            if trs[0] == "trs" and not np.linalg.norm(trs[2]) > 1e-12:
                raise FileFormatError(
                    f"{path}: nodes[{i}].rotation is a zero quaternion (glTF rotations are unit quaternions)"
                )
        # Every node's rest translation [N, 3], rotation [N, 4] and scale [N, 3], made once (a matrix
        # node's entries are the identity's: its matrix replaces the TRS product).
        identity = ("trs", np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.ones(3))
        self._rest_tables = {
            name: np.array(
                [(trs if trs[0] == "trs" else identity)[1 + k] for trs in self._rest_trs], dtype=np.float64
            ).reshape(len(nodes), width)
            for k, (name, width) in enumerate((("translation", 3), ("rotation", 4), ("scale", 3)))
        }
        self._clips = {}
        names = _unique_names([a.name or f"animation{i}" for i, a in enumerate(gltf.animations or [])])
        for name, animation in zip(names, gltf.animations or [], strict=True):
            self._clips[name] = self._read_clip(name, animation)
        self.meshes = self._read_meshes()
        if not self.meshes:
            raise FileFormatError(f"{path}: no mesh (no node with a mesh)")

    # --- nodes ---
    @property
    def node_parents(self) -> np.ndarray:
        """shape [node_count], int64: each node's parent node (-1: a root of the scene)."""
        return self._parents.copy()

    def _topological_order(self) -> list[int]:
        order, state = [], {}

        def visit(i: int) -> None:
            if state.get(i) == 2:
                return
            if state.get(i) == 1:
                raise FileFormatError(f"{self.path}: node hierarchy has a cycle at node {i}")
            state[i] = 1
            if self._parents[i] >= 0:
                visit(int(self._parents[i]))
            state[i] = 2
            order.append(i)

        for i in range(len(self._parents)):
            visit(i)
        return order

    def joint_parent(self, node: int, joints: list[int]) -> int:
        """The index in ``joints`` of a node's nearest ancestor among them, or -1 (a root of that set)."""
        position = {j: i for i, j in enumerate(joints)}
        parent = int(self._parents[node])
        while parent >= 0 and parent not in position:
            parent = int(self._parents[parent])
        return position.get(parent, -1)

    @staticmethod
    def _node_trs(node):
        if node.matrix is not None:
            return ("matrix", np.asarray(node.matrix, dtype=np.float64).reshape(4, 4))
        t = np.asarray(node.translation if node.translation is not None else [0, 0, 0], dtype=np.float64)
        r = np.asarray(node.rotation if node.rotation is not None else [0, 0, 0, 1], dtype=np.float64)
        s = np.asarray(node.scale if node.scale is not None else [1, 1, 1], dtype=np.float64)
        return ("trs", t, r, s)

    @property
    def animations(self) -> list[str]:
        """The clips' names, in file order."""
        return list(self._clips)

    @property
    def durations(self) -> dict[str, float]:
        """Each clip's length in seconds (its last key time)."""
        return {name: clip["duration"] for name, clip in self._clips.items()}

    def _read_clip(self, name: str, animation) -> dict:
        samplers = {}
        duration = 0.0
        for c, channel in enumerate(animation.channels or []):
            target = channel.target
            if target is None:
                raise FileFormatError(f"{self.path}: animation {name!r}: channel {c} has no target")
            if target.node is None or target.path not in ("translation", "rotation", "scale", "weights"):
                continue  # pointer targets are not applied
            if not isinstance(channel.sampler, int) or not 0 <= channel.sampler < len(animation.samplers or []):
                raise FileFormatError(f"{self.path}: animation {name!r}: sampler {channel.sampler!r} does not exist")
            sampler = animation.samplers[channel.sampler]
            interpolation = sampler.interpolation or "LINEAR"
            if interpolation not in ("LINEAR", "STEP", "CUBICSPLINE"):
                raise FileFormatError(f"{self.path}: animation {name!r}: unknown interpolation {interpolation!r}")
            times = np.asarray(self._reader.accessor(sampler.input, ("SCALAR",), f"animation {name!r} input"), float)
            values = np.asarray(self._reader.accessor(sampler.output, None, f"animation {name!r} output"), float)
            width = {"rotation": 4, "weights": None}.get(target.path, 3)
            if width is None:
                width = self._morph_target_count(target.node)
                if width == 0:
                    raise FileFormatError(
                        f"{self.path}: animation {name!r}: a weights channel on node {target.node}, which has no "
                        "morph targets"
                    )
            if not np.all(np.isfinite(times)) or np.any(np.diff(times) < 0):
                raise FileFormatError(f"{self.path}: animation {name!r}: key times are not finite and increasing")
            if values.size and not np.abs(values).max() <= FLOAT32_MAX:  # NaN fails the comparison too
                raise FileFormatError(
                    f"{self.path}: animation {name!r}: a {target.path} sampler holds NaN, infinite or "
                    "beyond-float32 values"
                )
            keys = len(times) * (3 if interpolation == "CUBICSPLINE" else 1)
            if values.size != keys * width or len(times) == 0:
                raise FileFormatError(
                    f"{self.path}: animation {name!r}: a {target.path} sampler has {len(times)} key times but "
                    f"{values.size // max(width, 1)} values (needs {keys})"
                )
            values = (
                values.reshape(len(times), 3, width) if interpolation == "CUBICSPLINE" else values.reshape(-1, width)
            )
            if target.path == "rotation":
                keys_values = values[:, 1] if interpolation == "CUBICSPLINE" else values
                lengths = np.linalg.norm(keys_values, axis=1)
                if np.any(lengths < 1e-12):
                    key = int(np.nonzero(lengths < 1e-12)[0][0])
                    raise FileFormatError(
                        f"{self.path}: animation {name!r}: rotation key {key} of node {target.node} is a zero "
                        "quaternion (glTF rotations are unit quaternions)"
                    )
            samplers[(target.node, target.path)] = _Sampler(times, values, interpolation, target.path)
            duration = max(duration, float(times[-1]) if len(times) else 0.0)
        return {"samplers": samplers, "duration": duration}

    def _morph_target_count(self, node: int) -> int:
        """How many morph targets the mesh of node ``node`` has (0 for none or no mesh)."""
        nodes, meshes = self._gltf.nodes or [], self._gltf.meshes or []
        if not isinstance(node, int) or not 0 <= node < len(nodes):
            raise FileFormatError(f"{self.path}: an animation channel targets node {node!r}, which does not exist")
        mesh = nodes[node].mesh
        if not isinstance(mesh, int) or not 0 <= mesh < len(meshes) or not meshes[mesh].primitives:
            return 0
        return len(meshes[mesh].primitives[0].targets or [])

    def shape_weights(self, node: int, defaults: np.ndarray, animation: str | None, time: float) -> np.ndarray:
        """shape [target_count]: node ``node``'s morph weights at ``time`` of a clip (its defaults unanimated)."""
        samplers = self._clips[animation]["samplers"] if animation is not None else {}
        if (node, "weights") not in samplers:
            return defaults
        return samplers[(node, "weights")].evaluate(finite_number("time", time, error=UsageError))

    def node_worlds(self, animation: str | None = None, time: float = 0.0) -> np.ndarray:
        """shape [node_count, 4, 4]: every node's world transform (row vectors) at ``time`` of a clip."""
        return self.node_worlds_at(animation, [finite_number("time", time, error=UsageError)])[0]

    def node_worlds_at(self, animation: str | None, times) -> np.ndarray:
        """shape [len(times), node_count, 4, 4]: every node's world transform (row vectors) at each of
        ``times`` (seconds) of a clip, the hierarchy walked once for all of them."""
        if animation is not None and animation not in self._clips:
            raise UsageError(
                f"{self.path}: no animation {animation!r} (animations: {', '.join(self._clips) or 'none'})"
            )
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(times)):
            raise UsageError(f"times: {times[~np.isfinite(times)][0]} (seconds, a finite number)")
        samplers = self._clips[animation]["samplers"] if animation is not None else {}
        count, node_count = len(times), len(self._rest_trs)
        # Every node's translation, rotation and scale at every time: the rest values, the clip's
        # samplers over them; matrix nodes are not animated (glTF: TRS only) and keep their matrix.
        trs = {path: np.repeat(rest[None], count, axis=0) for path, rest in self._rest_tables.items()}
        for (node, path), sampler in samplers.items():
            if path in trs and self._rest_trs[node][0] == "trs":
                trs[path][:, node] = sampler.evaluate_at(times)
        local = trs_matrices(trs["translation"], trs["rotation"], trs["scale"])
        worlds = np.empty((count, node_count, 4, 4))
        for i in self._order:
            if self._rest_trs[i][0] == "matrix":
                local[:, i] = self._rest_trs[i][1]
            parent = self._parents[i]
            worlds[:, i] = local[:, i] if parent < 0 else local[:, i] @ worlds[:, parent]
        return worlds

    # --- meshes ---
    def _read_meshes(self) -> list[GltfMesh]:
        gltf, reader = self._gltf, self._reader
        meshes = []
        for node_index, node in enumerate(gltf.nodes or []):
            if node.mesh is None:
                continue
            skins, mesh_list = gltf.skins or [], gltf.meshes or []
            name = node.name or "node"
            if not isinstance(node.mesh, int) or not 0 <= node.mesh < len(mesh_list):
                raise FileFormatError(
                    f"{self.path}: node {name!r}: mesh {node.mesh!r} of {len(mesh_list)} does not exist"
                )
            if node.skin is None:  # a rigid mesh: one region, its node, weight 1 (the node's world moves it)
                mesh = gltf.meshes[node.mesh]
                for p, primitive in enumerate(mesh.primitives):
                    meshes.append(
                        self._read_primitive(
                            mesh, p, primitive, [node_index], [self.node_names[node_index]], np.eye(4)[None], node_index
                        )
                    )
                continue
            if not isinstance(node.skin, int) or not 0 <= node.skin < len(skins):
                raise FileFormatError(f"{self.path}: node {name!r}: skin {node.skin!r} of {len(skins)} does not exist")
            skin = skins[node.skin]
            joints = list(skin.joints or [])
            if any(not isinstance(j, int) or not 0 <= j < len(self.node_names) for j in joints):
                raise FileFormatError(f"{self.path}: skin {node.skin}: a joint is not a node of the file")
            if skin.inverseBindMatrices is None:
                inverse_bind = np.tile(np.eye(4), (len(joints), 1, 1))
            else:
                ibm = reader.accessor(skin.inverseBindMatrices, ("MAT4",), "inverseBindMatrices")
                if len(ibm) != len(joints):
                    raise FileFormatError(
                        f"{self.path}: inverseBindMatrices has {len(ibm)} matrices for {len(joints)} joints"
                    )
                inverse_bind = np.asarray(ibm, dtype=np.float64).reshape(-1, 4, 4)  # column-major = row-vector form
            paths = [self.node_names[j] for j in joints]
            mesh = gltf.meshes[node.mesh]
            for p, primitive in enumerate(mesh.primitives):
                meshes.append(self._read_primitive(mesh, p, primitive, joints, paths, inverse_bind, node_index))
        return meshes

    def _read_primitive(self, mesh, p, primitive, joints, paths, inverse_bind, node_index) -> GltfMesh:
        reader = self._reader
        attributes = primitive.attributes
        name = (mesh.name or "mesh") + (f"/{p}" if len(mesh.primitives) > 1 else "")
        present = {key: value for key, value in vars(attributes).items() if value is not None}
        if present.get("POSITION") is None:
            raise FileFormatError(f"{self.path}: mesh {name!r} has no POSITION")
        reader.decode_primitive(primitive, name)
        points = np.asarray(reader.accessor(present["POSITION"], ("VEC3",), f"mesh {name!r} POSITION"), np.float64)
        index_sets, weight_sets = [], []
        n = 0
        while f"JOINTS_{n}" in present:
            if f"WEIGHTS_{n}" not in present:
                raise FileFormatError(f"{self.path}: mesh {name!r} has JOINTS_{n} but no WEIGHTS_{n}")
            index_sets.append(np.asarray(reader.accessor(present[f"JOINTS_{n}"], ("VEC4",), f"JOINTS_{n}"), np.int64))
            weight_sets.append(np.asarray(reader.accessor(present[f"WEIGHTS_{n}"], ("VEC4",), f"WEIGHTS_{n}"), float))
            n += 1
        skinned = self._gltf.nodes[node_index].skin is not None
        if not skinned:  # rigid: every point wholly on its node (JOINTS/WEIGHTS of an unskinned node unused)
            index_sets, weight_sets = [np.zeros((len(points), 1), np.int64)], [np.ones((len(points), 1))]
        elif not index_sets:
            raise FileFormatError(f"{self.path}: mesh {name!r} is skinned but has no JOINTS_0/WEIGHTS_0")
        indices = np.concatenate(index_sets, axis=1)
        weights = np.concatenate(weight_sets, axis=1)
        if indices.shape[0] != len(points) or weights.shape[0] != len(points):
            raise FileFormatError(f"{self.path}: mesh {name!r}: JOINTS/WEIGHTS counts differ from POSITION's")
        if indices.size and (indices.min() < 0 or indices.max() >= len(joints)):
            raise FileFormatError(f"{self.path}: mesh {name!r}: joint index {int(indices.max())} out of range")
        if np.any(weights < 0) or not np.all(np.isfinite(weights)):
            raise FileFormatError(f"{self.path}: mesh {name!r}: negative or non-finite weights")
        sums = weights.sum(axis=1)
        off = (sums > 0) & (np.abs(sums - 1.0) > _WEIGHT_TOLERANCE)
        # Heaviest first, normalized; empty slots (weight 0) become Houdini's (-1, -1) after the used pairs.
        indices, weights = ordered_pairs(indices, weights)
        capture = Capture(
            indices=indices,
            weights=weights,
            paths=paths,
            rest_inverse=inverse_bind,
            region_shapes=np.ones((len(joints), 4)),
            skel_root="/",
        )
        faces = None
        if primitive.indices is not None:
            faces = np.asarray(reader.accessor(primitive.indices, ("SCALAR",), f"mesh {name!r} indices"), np.int64)
        else:
            faces = np.arange(len(points), dtype=np.int64)
        mode = 4 if primitive.mode is None else primitive.mode
        if mode == 4 and faces.size % 3:
            raise FileFormatError(f"{self.path}: mesh {name!r}: {faces.size} triangle indices, not a multiple of 3")
        if mode == 4 and faces.size and (faces.min() < 0 or faces.max() >= len(points)):
            raise FileFormatError(f"{self.path}: mesh {name!r}: a triangle index is past its {len(points)} points")
        faces = faces.reshape(-1, 3) if mode == 4 else np.zeros((0, 3), dtype=np.int64)
        normals = uvs = None
        if attributes.NORMAL is not None:
            normals = np.asarray(reader.accessor(attributes.NORMAL, ("VEC3",), "NORMAL"), np.float64)
        tangents = None
        if attributes.TANGENT is not None:
            tangents = np.asarray(reader.accessor(attributes.TANGENT, ("VEC4",), "TANGENT"), np.float64)
            if len(tangents) != len(points):
                raise FileFormatError(f"{self.path}: mesh {name!r}: {len(tangents)} TANGENTs for {len(points)} points")
        if attributes.TEXCOORD_0 is not None:
            uvs = np.asarray(reader.accessor(attributes.TEXCOORD_0, ("VEC2",), "TEXCOORD_0"), np.float64)
        shapes, defaults = self._read_morph_targets(mesh, name, primitive, len(points), node_index)
        return GltfMesh(
            name=name,
            rest_points=points,
            faces=faces,
            normals=normals,
            uvs=uvs,
            capture=capture,
            joint_nodes=list(joints),
            tangents=tangents,
            renormalized_points=int(off.sum()),
            morph_targets=len(primitive.targets or []),
            shapes=shapes,
            node=node_index,
            default_shape_weights=defaults,
            skinned=skinned,
            _asset=self,
        )

    def _read_morph_targets(self, mesh, name: str, primitive, point_count: int, node_index: int):
        """(BlendShapes or None, default weights [target_count]) of a primitive's morph targets."""
        from ..model.shapes import BlendShapes

        targets = list(primitive.targets or [])
        if not targets:
            return None, np.zeros(0)
        names = (mesh.extras or {}).get("targetNames") if isinstance(mesh.extras, dict) else None
        if not (isinstance(names, list) and len(names) == len(targets) and all(isinstance(n, str) for n in names)):
            names = [f"target{i}" for i in range(len(targets))]
        shapes = []
        for i, target in enumerate(targets):
            fields = target if isinstance(target, dict) else vars(target)
            where = f"mesh {name!r} target {i}"
            spec = {}
            for key, field_name in (("POSITION", "offsets"), ("NORMAL", "normal_offsets")):
                if fields.get(key) is not None:
                    values = np.asarray(self._reader.accessor(fields[key], ("VEC3",), f"{where} {key}"), np.float64)
                    if len(values) != point_count:
                        raise FileFormatError(
                            f"{self.path}: {where} {key}: {len(values)} deltas for {point_count} points"
                        )
                    spec[field_name] = values
            spec.setdefault("offsets", np.zeros((point_count, 3)))
            shapes.append((names[i], spec))
        try:
            blend_shapes = BlendShapes.from_offsets(point_count, _unique_pairs(shapes), where=f"{self.path}: {name}")
        except RigError as error:  # a bad file, not a bad argument
            raise FileFormatError(str(error)) from None
        node = self._gltf.nodes[node_index]
        node_weights = getattr(node, "weights", None)  # pygltflib's Node may not carry glTF's node.weights
        defaults = node_weights if node_weights is not None else mesh.weights
        defaults = np.zeros(len(targets)) if defaults is None else np.asarray(defaults, dtype=np.float64)
        if defaults.shape != (len(targets),) or not np.all(np.isfinite(defaults)):
            raise FileFormatError(
                f"{self.path}: mesh {name!r}: default weights {defaults.tolist()} for {len(targets)} morph targets"
            )
        return blend_shapes, defaults


def _unique_pairs(pairs: list) -> list:
    """(name, spec) pairs with repeated names made unique (``_1``, ``_2``...)."""
    names = _unique_names([name for name, _ in pairs])
    return [(name, spec) for name, (_, spec) in zip(names, pairs, strict=True)]


def load_gltf(path, *, asset_type: type[GltfAsset] = GltfAsset) -> GltfAsset:
    """Read a ``.glb`` or ``.gltf`` file's skinned meshes and animations (needs pygltflib: ``pip install
    warp-skin[gltf]``); ``asset_type`` is the class made (a :class:`GltfAsset` subclass)."""
    path = input_file(path, "glTF file")
    if path.suffix.lower() not in (".glb", ".gltf"):
        raise FileFormatError(f"{path}: glTF files are .glb or .gltf")
    require("pygltflib", "gltf", "glTF files")
    from pygltflib import GLTF2

    try:
        with warnings.catch_warnings():  # pygltflib warns about damaged chunks; the checks below speak for them
            warnings.simplefilter("ignore")
            gltf = GLTF2().load(str(path))
    except Exception as error:  # pygltflib raises many kinds on a broken file
        raise FileFormatError(f"{path}: not a readable glTF file: {error}") from None
    if gltf is None:
        raise FileFormatError(f"{path}: not a readable glTF file")
    try:
        check_required_extensions(gltf, path)
        return asset_type(path, gltf, GltfData(gltf, path, glb=path.suffix.lower() == ".glb"))
    except WarpSkinError as error:  # e.g. a singular inverse bind matrix, found by Capture: name the file
        message = str(error)
        raise type(error)(message if str(path) in message else f"{path}: {message}") from None
