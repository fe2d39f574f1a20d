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
        array = np.ascontiguousarray(
            values, dtype={5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}[component]
        )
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
        """A GLB: the JSON chunk, then buffer 0 as the BIN chunk (written here: pygltflib's save_binary
        merges every buffer into one, which would drop a meshopt fallback buffer)."""
        import struct

        self.gltf.buffers[0].byteLength = len(self.blob)
        text = self.gltf.to_json(separators=(",", ":")).encode()
        text += b" " * (-len(text) % 4)
        blob = bytes(self.blob) + bytes(-len(self.blob) % 4)
        chunks = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(blob), 0x004E4942) + blob
        path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
        return path

    def save_embedded(self, path, media_type="application/gltf-buffer"):
        """A .gltf whose buffer 0 is a base64 data URI of ``media_type`` (as the Khronos "glTF-Embedded"
        samples are)."""
        import base64

        self.gltf.buffers[0].byteLength = len(self.blob)
        self.gltf.buffers[0].uri = f"data:{media_type};base64," + base64.b64encode(bytes(self.blob)).decode()
        self.gltf.save_json(str(path))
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


def arm_file(path, *, compression=None, embedded=None, required=(), rings=16, segments=24):
    """The demo tube arm (``warp_skin.demo``) as a two-joint glTF skin with a clip ``bend`` (the elbow
    turned 90 degrees about x over a second), written as ``path`` (.glb, or .gltf with a data URI).

    ``compression``: None, ``"draco"`` (POSITION, JOINTS_0, WEIGHTS_0 and the indices in one
    KHR_draco_mesh_compression bufferView, point order kept) or ``"meshopt"`` (every vertex and index view
    EXT_meshopt_compression'd into buffer 0, the views on a fallback buffer 1 with no data).
    ``embedded``: with a .gltf, the data URI's media type (``application/gltf-buffer``, ...); ``required``:
    names added to extensionsRequired."""
    from warp_skin import demo

    points = demo.arm_points(rings, segments).astype(np.float32)
    capture = demo.arm_capture(points)
    joints = np.zeros((len(points), 4), np.uint8)
    weights = np.zeros((len(points), 4), np.float32)
    k = capture.indices.shape[1]
    joints[:, :k] = np.maximum(capture.indices, 0)
    weights[:, :k] = np.where(capture.indices >= 0, capture.weights, 0)
    faces = demo_faces(rings, segments)
    b = Builder()
    layouts = []  # (view, count, stride, mode) of each view, for meshopt
    arrays = {}
    for name, values, component, kind in (
        ("POSITION", points, 5126, "VEC3"),
        ("JOINTS_0", joints, 5121, "VEC4"),
        ("WEIGHTS_0", weights, 5126, "VEC4"),
        ("indices", faces.reshape(-1, 1).astype(np.uint32), 5125, "SCALAR"),
    ):
        arrays[name] = b.accessor(values, component, kind)
        layouts.append((len(b.gltf.bufferViews) - 1, len(values), values.itemsize * values.shape[1], name))
    inverse_bind = b.accessor(capture.rest_inverse.reshape(-1, 16).astype(np.float32), 5126, "MAT4")
    times = b.accessor(np.array([[0.0], [1.0]]), 5126, "SCALAR")
    half = np.radians(90.0) / 2
    rotation = b.accessor(np.array([[0, 0, 0, 1.0], [np.sin(half), 0, 0, np.cos(half)]]), 5126, "VEC4")
    attributes = pygltflib.Attributes(
        POSITION=arrays["POSITION"], JOINTS_0=arrays["JOINTS_0"], WEIGHTS_0=arrays["WEIGHTS_0"]
    )
    primitive = pygltflib.Primitive(attributes=attributes, indices=arrays["indices"])
    b.gltf.meshes = [pygltflib.Mesh(name="arm", primitives=[primitive])]
    b.gltf.nodes = [
        pygltflib.Node(name="upper", children=[1]),
        pygltflib.Node(name="lower", translation=[0, 0, -1.0]),
        pygltflib.Node(name="arm", mesh=0, skin=0),
    ]
    b.gltf.scenes = [pygltflib.Scene(nodes=[0, 2])]
    b.gltf.skins = [pygltflib.Skin(joints=[0, 1], inverseBindMatrices=inverse_bind)]
    b.gltf.animations = [
        pygltflib.Animation(
            name="bend",
            samplers=[pygltflib.AnimationSampler(input=times, output=rotation)],
            channels=[
                pygltflib.AnimationChannel(sampler=0, target=pygltflib.AnimationChannelTarget(node=1, path="rotation"))
            ],
        )
    ]
    used = list(required)
    if compression == "draco":
        _draco(b, primitive, points, joints, weights, faces)
        used.append("KHR_draco_mesh_compression")
    elif compression == "meshopt":
        _meshopt(b, layouts)
        used.append("EXT_meshopt_compression")
    b.gltf.extensionsUsed = list(dict.fromkeys(used))
    b.gltf.extensionsRequired = list(dict.fromkeys(used))
    if embedded is not None:
        return b.save_embedded(path, embedded)
    return b.save(path)


def demo_faces(rings, segments):
    """The demo arm's triangles (two a quad of its ring grid), as ``demo.arm_obj_text`` lays its points."""
    quads = []
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            quads.append([a, b, b + segments, a + segments])
    quads = np.array(quads)
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.uint32)


def _draco(b, primitive, points, joints, weights, faces):
    import DracoPy

    data = DracoPy.encode(
        points, faces, quantization_bits=16, preserve_order=True, generic_attributes={0: joints, 1: weights}
    )
    decoded = DracoPy.decode(data)
    ids = {a["attribute_type"]: a["unique_id"] for a in decoded.attributes if a["attribute_type"] == 0}
    ids = {"POSITION": ids[0], "JOINTS_0": 0, "WEIGHTS_0": 1}
    while len(b.blob) % 4:
        b.blob.append(0)
    b.gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=len(b.blob), byteLength=len(data)))
    b.blob.extend(data)
    primitive.extensions = {
        "KHR_draco_mesh_compression": {"bufferView": len(b.gltf.bufferViews) - 1, "attributes": ids}
    }
    for index in (primitive.attributes.POSITION, primitive.attributes.JOINTS_0, primitive.attributes.WEIGHTS_0,
                  primitive.indices):  # fmt: skip
        b.gltf.accessors[index].bufferView = None  # no fallback: the data is in the Draco view alone


def _meshopt(b, layouts):
    import meshopt

    source = bytes(b.blob)
    compressed = bytearray()
    for view_index, count, stride, name in layouts:
        view = b.gltf.bufferViews[view_index]
        raw = np.frombuffer(source, np.uint8, view.byteLength, view.byteOffset).reshape(count, stride)
        if name == "indices":
            data = meshopt.encode_gltf_buffer(raw.view(np.uint32).reshape(-1), "TRIANGLES")
            mode = "TRIANGLES"
        else:
            data = meshopt.encode_gltf_buffer(raw, "ATTRIBUTES")
            mode = "ATTRIBUTES"
        while len(compressed) % 4:
            compressed.append(0)
        view.extensions = {"EXT_meshopt_compression": {
            "buffer": 0, "byteOffset": len(compressed), "byteLength": len(data), "byteStride": stride,
            "mode": mode, "count": count,
        }}  # fmt: skip
        view.buffer = 1
        compressed.extend(data)
    # Buffer 0: the compressed bytes, then every uncompressed view (the bind matrices, the clip) as before.
    offset = len(compressed) + (-len(compressed)) % 4
    plain = {view_index for view_index, *_ in layouts}
    for i, view in enumerate(b.gltf.bufferViews):
        if i not in plain:
            view.byteOffset += offset
    fallback = sum(b.gltf.bufferViews[i].byteLength + 4 for i in plain)
    b.blob = bytearray(compressed + bytes(offset - len(compressed)) + source)
    b.gltf.buffers.append(
        pygltflib.Buffer(byteLength=fallback, extensions={"EXT_meshopt_compression": {"fallback": True}})
    )
