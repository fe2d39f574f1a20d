"""Property-based fuzzing of every reader: malformed and edge documents give a package error with a message,
or a correct result; never another exception.

Each reader gets documents from hypothesis: JSON values of any shape swapped into a valid document at a
random place (capture, pose, rig files), random mutations of a valid file's bytes (Houdini binary and
ASCII geometry, OBJ, PLY, npz). The contract asserted: the reader returns, or raises a
``ws.WarpSkinError`` whose message names the file; nothing else escapes. A few hundred inputs a reader
keep the default run short; ``HYPOTHESIS_PROFILE=long`` runs many more (see the README).
"""

from __future__ import annotations

import json
import os

import pytest
from helpers import ROOT, SHARED_ASSETS

import warp_skin as ws
from warp_skin import demo
from warp_skin.io.files import load_pose_frames

hypothesis = pytest.importorskip("hypothesis", reason="hypothesis is not installed (the test extra)")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

settings.register_profile(
    "default", max_examples=120, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
settings.register_profile(
    "long", max_examples=20000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))

JSON_VALUES = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.sampled_from([1e39, -1e300, 0.0, -1.0, 1e-45])
    | st.text(max_size=8),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)


def json_paths(document, prefix=()):
    """Every place in a JSON document, as a path of keys and indices."""
    yield prefix
    if isinstance(document, dict):
        for key, value in document.items():
            yield from json_paths(value, (*prefix, key))
    elif isinstance(document, list):
        for index, value in enumerate(document[:6]):
            yield from json_paths(value, (*prefix, index))


def replaced(document, path, value):
    """A copy of ``document`` with the value at ``path`` replaced (or the whole document, for ``()``)."""
    if not path:
        return value
    copy = json.loads(json.dumps(document))
    target = copy
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    return copy


def assert_reads_or_refuses(read, path):
    try:
        read(path)
    except ws.WarpSkinError as error:
        assert str(path.name) in str(error) or str(path) in str(error), f"the message names no file: {error}"


@pytest.fixture(scope="module")
def documents(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    points = demo.arm_points(rings=4, segments=3)
    capture = demo.arm_capture(points)
    ws.save_capture(capture, folder / "capture.json")
    frames = {f: {"xforms": dict(zip(capture.paths, demo.arm_region_xforms(10.0 * f), strict=True))} for f in (1, 2)}
    ws.save_pose(folder / "pose.json", {}, frames=frames)
    rig = json.loads((ROOT / "examples" / "arm_rig.json").read_text())
    offsets = [[0.0, 0.1 * i, 0.0] for i in range(3)]
    shapes = ws.BlendShapes.from_offsets(
        len(points),
        {
            "dense": [[0.01, 0.0, 0.0]] * len(points),
            "sparse": {
                "indices": [0, 2, 5],
                "offsets": offsets,
                "inbetweens": [{"weight": 0.5, "indices": [0, 2, 5], "offsets": offsets}],
            },
        },
    )  # fmt: skip
    ws.save_shapes(folder / "shapes.json", shapes)
    return {
        "capture": json.loads((folder / "capture.json").read_text()),
        "pose": json.loads((folder / "pose.json").read_text()),
        "rig": rig,
        "shapes": json.loads((folder / "shapes.json").read_text()),
        "point_count": len(points),
    }


def fuzz_json(documents, kind, data, tmp_path, read):
    document = documents[kind]
    paths = list(json_paths(document))
    path = data.draw(st.sampled_from(paths))
    value = data.draw(JSON_VALUES)
    target = tmp_path / f"{kind}.json"
    target.write_text(json.dumps(replaced(document, path, value)))
    assert_reads_or_refuses(read, target)


@given(data=st.data())
def test_capture_json(documents, tmp_path, data):
    fuzz_json(documents, "capture", data, tmp_path, ws.load_capture)


@given(data=st.data())
def test_pose_json(documents, tmp_path, data):
    fuzz_json(documents, "pose", data, tmp_path, load_pose_frames)


@given(data=st.data())
def test_rig_json(documents, tmp_path, data):
    def read(path):
        rig = ws.Rig.load(path)
        rig.region_xforms(1.0)
        rig.region_xforms(2.5)

    fuzz_json(documents, "rig", data, tmp_path, read)


@given(data=st.data())
def test_shapes_json(documents, tmp_path, data):
    def read(path):
        shapes = ws.load_shapes(path)
        shapes.resolve_weights([0.5] * shapes.shape_count)
        shapes.point_table()

    fuzz_json(documents, "shapes", data, tmp_path, read)


def mutations(data, blob: bytes) -> bytes:
    """A few random edits of ``blob``: byte flips, cuts, insertions."""
    out = bytearray(blob)
    for _ in range(data.draw(st.integers(1, 4))):
        kind = data.draw(st.sampled_from(["flip", "cut", "insert", "truncate"]))
        at = data.draw(st.integers(0, max(len(out) - 1, 0)))
        if kind == "flip" and out:
            out[at] = data.draw(st.integers(0, 255))
        elif kind == "cut":
            del out[at : at + data.draw(st.integers(1, 64))]
        elif kind == "insert":
            out[at:at] = data.draw(st.binary(min_size=1, max_size=16))
        else:
            out = out[:at]
    return bytes(out)


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzzmesh")
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=4, segments=3))
    mesh = ws.load_mesh(folder / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    files = {"obj": (folder / "arm.obj").read_bytes()}
    for suffix in ("ply", "geo", "bgeo"):
        path = folder / f"arm.{suffix}"
        ws.save_mesh(path, mesh, capture=capture if suffix != "ply" else None)
        files[suffix] = path.read_bytes()
    return files


@pytest.mark.parametrize("suffix", ["obj", "ply", "geo", "bgeo"])
@given(data=st.data())
def test_mesh_files(mesh_files, tmp_path, suffix, data):
    target = tmp_path / f"mutated.{suffix}"
    target.write_bytes(mutations(data, mesh_files[suffix]))
    assert_reads_or_refuses(ws.load_mesh, target)


@pytest.fixture(scope="module")
def morph_glb(tmp_path_factory):
    pytest.importorskip("pygltflib", reason="the gltf extra is not installed")
    from gltf_files import two_joint_file

    return two_joint_file(tmp_path_factory.mktemp("fuzzglb"), byte_weights=False, morph="CUBICSPLINE").read_bytes()


@given(data=st.data())
def test_gltf_with_morph_targets(morph_glb, tmp_path, data):
    def read(path):
        asset = ws.load_gltf(path)
        ws.deform_gltf(asset, "bend", 0.7)

    target = tmp_path / "mutated.glb"
    target.write_bytes(mutations(data, morph_glb))
    assert_reads_or_refuses(read, target)


@given(data=st.data())
def test_houdini_sample_bgeo_sc(tmp_path, data):
    pytest.importorskip("blosc", reason="the houdini extra is not installed")
    sample = SHARED_ASSETS / "houdini" / "grid_capture.bgeo.sc"
    if not sample.is_file():
        pytest.skip(f"{sample} is not here")
    target = tmp_path / "mutated.bgeo.sc"
    target.write_bytes(mutations(data, sample.read_bytes()))
    assert_reads_or_refuses(ws.load_mesh, target)


def test_a_valid_document_reads(documents, tmp_path):
    # The fuzzers' starting points are valid: unmutated, they read.
    readers = (
        ("capture", ws.load_capture),
        ("pose", load_pose_frames),
        ("rig", ws.Rig.load),
        ("shapes", ws.load_shapes),
    )
    for kind, read in readers:
        (tmp_path / f"{kind}.json").write_text(json.dumps(documents[kind]))
        read(tmp_path / f"{kind}.json")


@given(data=st.data())
def test_houdini_multi_chunk_container(tmp_path, data):
    pytest.importorskip("blosc", reason="the houdini extra is not installed")
    sample = SHARED_ASSETS / "houdini" / "splatter_2chunks.bgeo.sc"
    if not sample.is_file():
        pytest.skip(f"{sample} is not here")
    raw = sample.read_bytes()
    # Mutations where the container's own fields are: the header, the offsets table and the trailer.
    head, tail = raw[:64], raw[-64:]
    mutated = mutations(data, head + tail)
    target = tmp_path / "mutated.bgeo.sc"
    target.write_bytes(mutated[:64] + raw[64:-64] + mutated[64:] if len(mutated) >= 128 else mutated)
    assert_reads_or_refuses(ws.load_mesh, target)


@pytest.fixture(scope="module")
def array_attribute_files(tmp_path_factory):
    """A small skin in binary and ASCII with the unpacked capture and a KineFX capture's array attributes."""
    import numpy as np

    from warp_skin.io import houdini

    folder = tmp_path_factory.mktemp("fuzzarrays")
    (folder / "arm.obj").write_text(demo.arm_obj_text(rings=4, segments=3))
    mesh = ws.load_mesh(folder / "arm.obj")
    capture = demo.arm_capture(mesh.points)
    files = {}
    for suffix in ("geo", "bgeo"):
        ws.save_mesh(folder / f"arm.{suffix}", mesh, capture=capture, capture_form="unpacked")
        geometry = houdini.read_geometry(folder / f"arm.{suffix}")
        geometry.set_string_arrays("detail", "capt_names", [capture.paths])
        geometry.set_arrays("detail", "capt_parents", [np.arange(capture.region_count) - 1], storage="int32")
        rest = np.linalg.inv(capture.rest_inverse).reshape(-1)
        geometry.set_arrays("detail", "capt_xforms", [rest], size=16)
        houdini.write_geometry(folder / f"arm.{suffix}", geometry)
        files[suffix] = (folder / f"arm.{suffix}").read_bytes()
    return files


@pytest.mark.parametrize("suffix", ["geo", "bgeo"])
@given(data=st.data())
def test_houdini_array_attributes_and_the_unpacked_capture(array_attribute_files, tmp_path, suffix, data):
    def read(path):
        ws.load_capture(path)
        ws.load_skeleton(path)

    target = tmp_path / f"mutated.{suffix}"
    target.write_bytes(mutations(data, array_attribute_files[suffix]))
    assert_reads_or_refuses(read, target)
