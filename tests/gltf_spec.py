"""glTF 2.0 skinning as the specification words it, in float64 numpy, apart from warp_skin's reader (a
helper module): the file parsed by pygltflib, accessors decoded here, column vectors throughout
(``world = parent . T . R . S``, ``jointMatrix = world(joint) . inverseBindMatrix``, a vertex at
``sum(w . jointMatrix) . (rest + sum(weight . morph delta))``), an animation evaluated at its keys."""

from __future__ import annotations

import numpy as np
import pygltflib

_DTYPES = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def column_trs(t, r, s) -> np.ndarray:
    """shape [4, 4]: glTF's column-vector ``T . R . S`` of a translation, quaternion (x, y, z, w), scale."""
    x, y, z, w = np.asarray(r, dtype=np.float64) / np.linalg.norm(r)
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    m = np.eye(4)
    m[:3, :3] = rotation @ np.diag(s)
    m[:3, 3] = t
    return m


def _field(attributes, name: str):
    """An attribute's accessor: pygltflib loads a morph target as a dict, a primitive's as an object."""
    return attributes.get(name) if isinstance(attributes, dict) else getattr(attributes, name)


class SpecFile:
    """A glTF file's meshes posed by the spec's arithmetic."""

    def __init__(self, path):
        self.gltf = pygltflib.GLTF2().load(str(path))
        if str(path).endswith(".glb"):
            self.blob = self.gltf.binary_blob()
        else:
            self.blob = (path.parent / self.gltf.buffers[0].uri).read_bytes()
        self.parents = {child: i for i, node in enumerate(self.gltf.nodes) for child in node.children or []}

    def accessor(self, index: int) -> np.ndarray:
        accessor = self.gltf.accessors[index]
        view = self.gltf.bufferViews[accessor.bufferView]
        dtype = np.dtype(_DTYPES[accessor.componentType])
        width = _WIDTHS[accessor.type]
        assert view.byteStride in (None, 0, width * dtype.itemsize)
        start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
        values = np.frombuffer(self.blob, dtype, count=accessor.count * width, offset=start)
        return values.reshape(accessor.count, width).astype(np.float64)

    def posed(self, animation: str, key: int) -> dict[str, np.ndarray]:
        """Each skinned mesh node's points (by node name), shape [N, 3], at key ``key`` of ``animation``."""
        clip = next(a for a in self.gltf.animations if a.name == animation)
        trs = {
            i: [np.array(v, dtype=np.float64) for v in (n.translation or [0, 0, 0], n.rotation or [0, 0, 0, 1])]
            + [np.array(n.scale or [1, 1, 1], dtype=np.float64)]
            for i, n in enumerate(self.gltf.nodes)
        }
        morph = {}
        slot = {"translation": 0, "rotation": 1, "scale": 2}
        for channel in clip.channels:
            sampler = clip.samplers[channel.sampler]
            output = self.accessor(sampler.output)
            node, path = channel.target.node, channel.target.path
            if path == "weights":
                count = len(output) // self.accessor(sampler.input).shape[0]
                morph[node] = output[key * count : (key + 1) * count, 0]
            else:
                trs[node][slot[path]] = output[key]
        worlds = {}

        def world(i):
            if i not in worlds:
                local = column_trs(*trs[i])
                worlds[i] = world(self.parents[i]) @ local if i in self.parents else local
            return worlds[i]

        out = {}
        for i, node in enumerate(self.gltf.nodes):
            if node.mesh is None or node.skin is None:
                continue
            primitive = self.gltf.meshes[node.mesh].primitives[0]
            attributes = primitive.attributes
            points = self.accessor(attributes.POSITION)
            for t, target in enumerate(primitive.targets or []):
                weight = morph.get(i, self.gltf.meshes[node.mesh].weights)[t]
                points = points + weight * self.accessor(_field(target, "POSITION"))
            skin = self.gltf.skins[node.skin]
            ibm = self.accessor(skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
            joint_matrices = np.stack([world(j) @ m for j, m in zip(skin.joints, ibm, strict=True)])
            skinning = np.zeros((len(points), 4, 4))
            k = 0
            while getattr(attributes, f"JOINTS_{k}", None) is not None:
                joints = self.accessor(getattr(attributes, f"JOINTS_{k}")).astype(np.int64)
                weights = self.accessor(getattr(attributes, f"WEIGHTS_{k}"))
                skinning += np.einsum("nk,nkij->nij", weights, joint_matrices[joints])
                k += 1
            homogeneous = np.concatenate([points, np.ones((len(points), 1))], axis=1)
            out[node.name] = np.einsum("nij,nj->ni", skinning, homogeneous)[:, :3]
        return out
