"""Small synthetic glTF files for the tests (a helper module, not a test module): a buffer builder and a
two-joint skin with optional morph targets and samplers."""

from __future__ import annotations

import numpy as np
import pygltflib


class Builder:
    """Packs numpy arrays into one buffer and makes accessors for them."""

    def __init__(self):
        self.blob = bytearray()
        self.gltf = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"), scene=0)
        self.gltf.buffers = [pygltflib.Buffer(byteLength=0)]

    def accessor(self, values, component, kind, normalized=False):
        array = np.ascontiguousarray(values, dtype={5121: np.uint8, 5123: np.uint16, 5126: np.float32}[component])
        while len(self.blob) % 4:
            self.blob.append(0)
        self.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=array.nbytes))
        self.blob.extend(array.tobytes())
        count = array.shape[0]
        extra = {}
        if kind in ("VEC3",) and component == 5126:
            extra = {"min": array.min(0).tolist(), "max": array.max(0).tolist()}
        self.gltf.accessors.append(
            pygltflib.Accessor(
                bufferView=len(self.gltf.bufferViews) - 1,
                componentType=component,
                count=count,
                type=kind,
                normalized=normalized,
                **extra,
            )
        )
        return len(self.gltf.accessors) - 1

    def save(self, path):
        self.gltf.buffers[0].byteLength = len(self.blob)
        self.gltf.set_binary_blob(bytes(self.blob))
        self.gltf.save_binary(str(path))
        return path


def two_joint_file(
    tmp_path,
    *,
    joints_1=False,
    byte_weights=True,
    with_ibm=True,
    ibm_type="MAT4",
    interpolation="LINEAR",
    skin=True,
    name="two.glb",
    morph=None,
):
    """A two-joint strip; ``morph``: with two morph targets (POSITION; NORMAL on the first), default
    weights (0.25, 0) and a weights channel with ``morph`` interpolation (keys MORPH_KEYS)."""
    b = Builder()
    points = np.array([[10, 0, 0], [10, 1, 0], [10, 2, 0], [11, 2, 0]], dtype=np.float32)  # bound under the root
    position = b.accessor(points, 5126, "VEC3")
    indices = b.accessor(np.array([0, 1, 2, 1, 3, 2], np.uint16).reshape(-1, 1), 5123, "SCALAR")
    joints = np.array([[0, 1, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]], np.uint8)
    if byte_weights:
        weights = b.accessor(
            np.array([[255, 0, 0, 0], [128, 127, 0, 0], [255, 0, 0, 0], [200, 0, 0, 0]], np.uint8),
            5121,
            "VEC4",
            normalized=True,
        )
    else:
        weights = b.accessor(np.array([[1, 0, 0, 0], [0.5, 0.5, 0, 0], [1, 0, 0, 0], [1, 0, 0, 0]]), 5126, "VEC4")
    attributes = pygltflib.Attributes(POSITION=position, JOINTS_0=b.accessor(joints, 5121, "VEC4"), WEIGHTS_0=weights)
    if joints_1:
        attributes.JOINTS_1 = b.accessor(np.array([[1, 0, 0, 0]] * 4, np.uint8), 5121, "VEC4")
        attributes.WEIGHTS_1 = b.accessor(np.array([[0.25, 0, 0, 0]] * 4), 5126, "VEC4")
    primitive = pygltflib.Primitive(attributes=attributes, indices=indices)
    mesh = pygltflib.Mesh(name="strip", primitives=[primitive])
    if morph:
        attributes.NORMAL = b.accessor(np.tile([[0, 0, 1.0]], (4, 1)), 5126, "VEC3")
        primitive.targets = [
            {"POSITION": b.accessor(MORPH_DELTAS[0], 5126, "VEC3"), "NORMAL": b.accessor(MORPH_NORMALS, 5126, "VEC3")},
            {"POSITION": b.accessor(MORPH_DELTAS[1], 5126, "VEC3")},
        ]
        mesh.weights = [0.25, 0.0]
        mesh.extras = {"targetNames": ["puff", "twist"]}
    b.gltf.meshes = [mesh]
    # Nodes: 0 a matrix root (translate x by 10), 1 joint "root", 2 joint "tip" (child, at y = 1), 3 the skin.
    root_matrix = np.eye(4)
    root_matrix[3, :3] = [10, 0, 0]  # column-major storage: translation in elements 12-14
    b.gltf.nodes = [
        pygltflib.Node(name="rig", matrix=root_matrix.reshape(-1).tolist(), children=[1]),
        pygltflib.Node(name="joint", children=[2]),
        pygltflib.Node(name="joint", translation=[0, 1, 0]),  # a repeated name: made unique
        pygltflib.Node(name="strip", mesh=0, skin=0 if skin else None, translation=[5, 5, 5]),
    ]
    b.gltf.scenes = [pygltflib.Scene(nodes=[0, 3])]
    if skin:
        inverse_bind = None
        if with_ibm:
            binds = np.stack([np.eye(4), np.eye(4)])
            binds[1, 3, :3] = [0, -1, 0]  # joint 2 rests at y = 1
            binds[:, 3, 0] -= 10  # under the matrix root
            width = {"MAT4": (16, "MAT4"), "VEC4": (4, "VEC4")}[ibm_type]
            inverse_bind = b.accessor(binds.reshape(-1, width[0]), 5126, width[1])
        b.gltf.skins = [pygltflib.Skin(joints=[1, 2], inverseBindMatrices=inverse_bind)]
    times = b.accessor(np.array([[0.0], [1.0], [2.0]]), 5126, "SCALAR")
    angle = np.radians([0.0, 90.0, 0.0])
    quats = np.stack([np.zeros(3), np.zeros(3), np.sin(angle / 2), np.cos(angle / 2)], axis=1)  # about z
    if interpolation == "CUBICSPLINE":
        tangents = np.zeros_like(quats)
        tangents[0] = [0, 0, 0.5, 0.0]
        quats = np.stack([tangents, quats, tangents], axis=1).reshape(-1, 4)
    rotation = b.accessor(quats, 5126, "VEC4")
    samplers = [pygltflib.AnimationSampler(input=times, output=rotation, interpolation=interpolation)]
    channels = [pygltflib.AnimationChannel(sampler=0, target=pygltflib.AnimationChannelTarget(node=2, path="rotation"))]
    if morph:
        keys = MORPH_KEYS if morph != "CUBICSPLINE" else np.stack([MORPH_TANGENTS, MORPH_KEYS, MORPH_TANGENTS], 1)
        output = b.accessor(keys.reshape(-1, 1), 5126, "SCALAR")
        samplers.append(pygltflib.AnimationSampler(input=times, output=output, interpolation=morph))
        channels.append(
            pygltflib.AnimationChannel(sampler=1, target=pygltflib.AnimationChannelTarget(node=3, path="weights"))
        )
    b.gltf.animations = [pygltflib.Animation(name="bend", samplers=samplers, channels=channels)]
    return b.save(tmp_path / name)


MORPH_DELTAS = np.array(
    [[[0, 0, 1], [0, 0, 2], [0, 0, 0], [0.5, 0, 0]], [[0, 1, 0], [0, 0, 0], [1, 0, 0], [0, 0, -1]]], np.float32
)
MORPH_NORMALS = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 0], [0, 0, 0]], np.float32)
MORPH_KEYS = np.array([[0.0, 1.0], [1.0, 0.5], [0.2, 0.0]])  # two weights at t = 0, 1, 2
MORPH_TANGENTS = np.array([[0.3, -0.2], [0.1, 0.1], [-0.4, 0.0]])
