"""glTF skins and animations in, USD point caches out.

The reference here is written from the glTF 2.0 spec, apart from warp_skin/gltf.py: its own accessor
decoding, column-vector matrices (world = parent @ T @ R @ S, joint matrix = world @ inverseBind) and its
own LINEAR sampler, in float64.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from helpers import ROBOT, assert_scene_matches_threejs, run_cli
from reference import blended_linear_3x3, lbs_vectorized

import warp_skin as ws
from warp_skin.pipeline.animation import deform_gltf

pygltflib = pytest.importorskip("pygltflib", reason="pygltflib is not installed (the gltf extra)")
from gltf_files import MORPH_DELTAS, MORPH_KEYS, MORPH_NORMALS, MORPH_TANGENTS, two_joint_file  # noqa: E402
from gltf_spec import column_trs  # noqa: E402

# --- an independent float64 glTF skinning reference --------------------------------------------------
_DTYPES = {5121: np.uint8, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


def raw_accessor(gltf, index):
    accessor = gltf.accessors[index]
    view = gltf.bufferViews[accessor.bufferView]
    dtype = np.dtype(_DTYPES[accessor.componentType])
    width = _WIDTH[accessor.type]
    blob = gltf.binary_blob()
    stride = view.byteStride or dtype.itemsize * width
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    rows = [np.frombuffer(blob, dtype=dtype, count=width, offset=start + i * stride) for i in range(accessor.count)]
    values = np.array(rows, dtype=np.float64)
    if accessor.normalized:
        values /= np.iinfo(dtype).max
    return values


def reference_sample(gltf, animation_name, node, path, default, time):
    animation = next(a for a in gltf.animations if a.name == animation_name)
    for channel in animation.channels:
        if channel.target.node == node and channel.target.path == path:
            sampler = animation.samplers[channel.sampler]
            times = raw_accessor(gltf, sampler.input)[:, 0]
            values = raw_accessor(gltf, sampler.output)
            time = min(max(time, times[0]), times[-1])
            k = max(0, min(int(np.searchsorted(times, time, side="right")) - 1, len(times) - 2))
            u = 0.0 if times[k + 1] == times[k] else (time - times[k]) / (times[k + 1] - times[k])
            a, b = values[k], values[k + 1]
            if path != "rotation":
                return a + u * (b - a)
            if np.dot(a, b) < 0:
                b = -b
            theta = np.arccos(np.clip(np.dot(a, b), -1, 1))
            if theta < 1e-6:
                q = a + u * (b - a)
            else:
                q = (np.sin((1 - u) * theta) * a + np.sin(u * theta) * b) / np.sin(theta)
            return q / np.linalg.norm(q)
    return np.asarray(default, dtype=np.float64)


def reference_worlds(gltf, animation=None, time=0.0):
    parents = {child: i for i, node in enumerate(gltf.nodes) for child in (node.children or [])}
    worlds = {}

    def world(i):
        if i not in worlds:
            node = gltf.nodes[i]
            if node.matrix is not None:
                local = np.array(node.matrix, dtype=np.float64).reshape(4, 4).T
            else:
                t = node.translation or [0, 0, 0]
                r = node.rotation or [0, 0, 0, 1]
                s = node.scale or [1, 1, 1]
                if animation is not None:
                    t = reference_sample(gltf, animation, i, "translation", t, time)
                    r = reference_sample(gltf, animation, i, "rotation", r, time)
                    s = reference_sample(gltf, animation, i, "scale", s, time)
                local = column_trs(t, r, s)
            worlds[i] = local if i not in parents else world(parents[i]) @ local
        return worlds[i]

    return [world(i) for i in range(len(gltf.nodes))]


def reference_skin(gltf, node_index, primitive_index, animation=None, time=0.0):
    node = gltf.nodes[node_index]
    skin = gltf.skins[node.skin]
    attributes = gltf.meshes[node.mesh].primitives[primitive_index].attributes
    positions = raw_accessor(gltf, attributes.POSITION)
    joints = raw_accessor(gltf, attributes.JOINTS_0).astype(int)
    weights = raw_accessor(gltf, attributes.WEIGHTS_0)
    weights /= weights.sum(axis=1, keepdims=True)
    inverse_bind = raw_accessor(gltf, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    worlds = reference_worlds(gltf, animation, time)
    joint_matrices = np.stack([worlds[j] @ inverse_bind[k] for k, j in enumerate(skin.joints)])
    homogeneous = np.concatenate([positions, np.ones((len(positions), 1))], axis=1)
    blended = np.einsum("nk,nkij->nij", weights, joint_matrices[joints])
    return np.einsum("nij,nj->ni", blended, homogeneous)[:, :3]


def reference_rigid(gltf, node_index, primitive_index, animation=None, time=0.0):
    """A node-parented mesh: its POSITIONs by the node's world matrix (column vectors)."""
    attributes = gltf.meshes[gltf.nodes[node_index].mesh].primitives[primitive_index].attributes
    positions = raw_accessor(gltf, attributes.POSITION)
    world = reference_worlds(gltf, animation, time)[node_index]
    return (np.concatenate([positions, np.ones((len(positions), 1))], axis=1) @ world.T)[:, :3]


def reference_scene(gltf, animation=None, time=0.0):
    """Every primitive a viewer draws, in node order: skinned by the spec, rigid by the node's world."""
    out = []
    for i, node in enumerate(gltf.nodes):
        if node.mesh is None:
            continue
        reference = reference_skin if node.skin is not None else reference_rigid
        out += [reference(gltf, i, p, animation, time) for p in range(len(gltf.meshes[node.mesh].primitives))]
    return out


# --- the real asset ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def robot():
    if not ROBOT.is_file():
        pytest.skip("shared/assets/RobotExpressive.glb is not beside the checkout")
    return ws.load_gltf(ROBOT), pygltflib.GLTF2().load(str(ROBOT))


def test_robot_loads_every_mesh_a_viewer_draws(robot):
    asset, _ = robot
    skinned = [m for m in asset.meshes if m.skinned]
    assert [m.name for m in skinned] == ["Hand.R/0", "Hand.R/1", "Hand.L/0", "Hand.L/1"]
    assert [len(m.rest_points) for m in skinned] == [256, 298, 256, 298]  # 554 points a hand
    assert len(asset.meshes) == 19 and sum(len(m.rest_points) for m in asset.meshes) == 7214
    rigid = [m for m in asset.meshes if not m.skinned]
    assert {m.name for m in rigid} >= {"Torso/0", "Head/2", "Foot.L", "LowerLeg.R"} and len(rigid) == 15
    assert all(m.capture.region_count == 1 and (m.capture.indices == 0).all() for m in rigid)
    assert len(asset.animations) == 14 and "Wave" in asset.animations and asset.durations["Wave"] > 1.0
    for mesh in skinned:
        assert mesh.capture.region_count == 43 and len(set(mesh.capture.paths)) == 43
        np.testing.assert_allclose(mesh.capture.weight_sums(), 1.0, atol=1e-6)
        assert mesh.renormalized_points > 0  # this asset's weights sum to up to 1.75: renormalized, reported


@pytest.mark.parametrize(
    "animation, time", [(None, 0.0), ("Wave", 0.0), ("Wave", 0.77), ("Walking", 0.4), ("Dance", 99.0)]
)
def test_robot_deforms_as_the_gltf_spec_says(robot, device, animation, time):
    asset, gltf = robot
    deformed = deform_gltf(asset, animation, time, device=device)
    expected = reference_scene(gltf, animation, time)
    size = np.ptp(np.concatenate(expected), axis=0).max()
    for out, ref in zip(deformed, expected, strict=True):
        np.testing.assert_allclose(out, ref, atol=1e-5 * size)


def test_robot_matches_usdskel_on_the_same_joint_matrices(robot):
    pytest.importorskip("pxr")
    from pxr import UsdSkel
    from usd_reference import usdskel_skin

    asset, _ = robot
    for mesh in (m for m in asset.meshes if m.skinned):
        xforms = mesh.region_xforms("Wave", 0.9)
        out = ws.deform(mesh.rest_points, mesh.capture, xforms, device="cpu")
        expected = usdskel_skin(UsdSkel.Tokens.classicLinear, mesh.rest_points, mesh.capture, xforms)
        np.testing.assert_allclose(out, expected, atol=1e-5 * np.abs(expected).max())


def test_bad_animation_and_time(robot):
    asset, _ = robot
    with pytest.raises(ws.WarpSkinError, match="no animation 'Moonwalk'"):
        deform_gltf(asset, "Moonwalk", 0.0)
    with pytest.raises(ws.WarpSkinError, match="time: expected a number, got 'soon'"):
        asset.meshes[0].region_xforms("Wave", "soon")


# --- small synthetic files (tests/gltf_files.py) -----------------------------------------------------
def morph_weights_at(interpolation: str, time: float) -> np.ndarray:
    """The weights channel evaluated as the glTF spec writes it (keys at t = 0, 1, 2; clamped)."""
    if time <= 0:
        return MORPH_KEYS[0]
    if time >= 2:
        return MORPH_KEYS[2]
    i, u = int(time), time - int(time)
    if interpolation == "STEP":
        return MORPH_KEYS[i]
    if interpolation == "LINEAR":
        return (1 - u) * MORPH_KEYS[i] + u * MORPH_KEYS[i + 1]
    h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, u**3 - u**2
    # CUBICSPLINE: out-tangent of key i, in-tangent of key i + 1, both scaled by the key interval (1 s).
    return h00 * MORPH_KEYS[i] + h10 * MORPH_TANGENTS[i] + h01 * MORPH_KEYS[i + 1] + h11 * MORPH_TANGENTS[i + 1]


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP", "CUBICSPLINE"])
@pytest.mark.parametrize("time", [None, 0.0, 0.4, 1.0, 1.7, 3.0])
def test_morph_targets_apply_before_skinning(tmp_path, interpolation, time):
    asset = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False, morph=interpolation))
    mesh = asset.meshes[0]
    assert mesh.shapes.names == ["puff", "twist"] and mesh.morph_targets == 2
    animation = None if time is None else "bend"
    weights = np.array([0.25, 0.0]) if time is None else morph_weights_at(interpolation, time)
    np.testing.assert_allclose(mesh.shape_weights(animation, time or 0.0), weights, atol=1e-6)
    shaped = mesh.rest_points + np.einsum("s,sij->ij", weights, MORPH_DELTAS)
    xforms = mesh.region_xforms(animation, time or 0.0)
    expected = lbs_vectorized(shaped, mesh.capture.indices, mesh.capture.weights, mesh.capture.rest_inverse, xforms)
    np.testing.assert_allclose(deform_gltf(asset, animation, time or 0.0)[0], expected, atol=1e-5)


def test_morph_normals_and_animate_cli(tmp_path):
    path = two_joint_file(tmp_path, byte_weights=False, morph="LINEAR")
    mesh = ws.load_gltf(path).meshes[0]
    deformer = ws.Deformer(mesh.capture, mesh.rest_points, shapes=mesh.shapes)
    xforms = mesh.region_xforms("bend", 0.5)
    out = deformer.deform_vectors(mesh.normals, xforms, shape_weights=[0.5, 0.75])
    morphed = mesh.normals + 0.5 * MORPH_NORMALS
    morphed /= np.linalg.norm(morphed, axis=1, keepdims=True)
    cap = mesh.capture
    linear = blended_linear_3x3(cap.indices, cap.weights, cap.rest_inverse, xforms)  # the float64 reference
    expected = np.einsum("ni,nij->nj", morphed, np.linalg.inv(linear).transpose(0, 2, 1))
    np.testing.assert_allclose(out, expected / np.linalg.norm(expected, axis=1, keepdims=True), atol=1e-5)
    result = run_cli("animate", path, "--animation", "bend", "--fps", "2", "-o", "m.$F.ply", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    frame2 = ws.load_mesh(tmp_path / "m.2.ply").points  # frame 2 = t 0.5 s
    np.testing.assert_allclose(frame2, deform_gltf(ws.load_gltf(path), "bend", 0.5)[0], atol=1e-5)


def test_bad_morph_targets(tmp_path):
    path = two_joint_file(tmp_path, byte_weights=False, morph="LINEAR")
    gltf = pygltflib.GLTF2().load(str(path))
    gltf.meshes[0].weights = [0.5]
    gltf.save_binary(str(tmp_path / "w.glb"))
    with pytest.raises(ws.FileFormatError, match=r"default weights \[0.5\] for 2 morph targets"):
        ws.load_gltf(tmp_path / "w.glb")
    gltf = pygltflib.GLTF2().load(str(path))
    gltf.accessors[gltf.meshes[0].primitives[0].targets[1]["POSITION"]].count = 3
    gltf.save_binary(str(tmp_path / "c.glb"))
    with pytest.raises(ws.FileFormatError, match="target 1 POSITION: 3 deltas for 4 points"):
        ws.load_gltf(tmp_path / "c.glb")


def test_synthetic_skin_decodes_weights_names_and_matrices(tmp_path):
    asset = ws.load_gltf(two_joint_file(tmp_path))
    mesh = asset.meshes[0]
    assert mesh.capture.paths == ["joint", "joint_1"]
    # Normalized unsigned bytes decoded; (128, 127)/255 renormalized; empty slots (weight 0) are (-1, -1).
    np.testing.assert_allclose(mesh.capture.weights[1, :2], [128 / 255, 127 / 255], atol=1e-6)
    assert mesh.capture.indices[0].tolist() == [0, -1, -1, -1]
    assert mesh.renormalized_points == 1  # point 3's 200/255 does not sum to 1: renormalized, counted
    np.testing.assert_allclose(mesh.capture.weight_sums(), 1.0, atol=1e-6)
    np.testing.assert_allclose(mesh.capture.rest_inverse[1][3, :3], [-10, -1, 0])
    # At rest the skin sits where it was bound; the skinned node's own transform (5, 5, 5) is ignored.
    np.testing.assert_allclose(deform_gltf(asset, None, 0.0)[0], mesh.rest_points, atol=1e-6)


def test_synthetic_linear_animation_bends_the_tip_joint(tmp_path):
    asset = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False))
    out = deform_gltf(asset, "bend", 1.0)[0]
    # Joint 2 (at (10, 1)) turned 90 degrees about z: the point at (10, 2), fully on it, goes to (9, 1).
    np.testing.assert_allclose(out[2], [9, 1, 0], atol=1e-5)
    np.testing.assert_allclose(
        deform_gltf(asset, "bend", 0.5)[0][2], [10 - np.sin(np.pi / 4), 1 + np.cos(np.pi / 4), 0], atol=1e-5
    )  # slerp: 45 degrees at the middle
    np.testing.assert_allclose(deform_gltf(asset, "bend", 5.0)[0], deform_gltf(asset, "bend", 2.0)[0])  # clamped


def test_step_and_cubicspline_samplers(tmp_path):
    step = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False, interpolation="STEP", name="step.glb"))
    np.testing.assert_allclose(deform_gltf(step, "bend", 0.99)[0][2], [10, 2, 0], atol=1e-5)  # holds the first key
    np.testing.assert_allclose(deform_gltf(step, "bend", 1.0)[0][2], [9, 1, 0], atol=1e-5)
    cubic = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False, interpolation="CUBICSPLINE", name="c.glb"))
    np.testing.assert_allclose(deform_gltf(cubic, "bend", 1.0)[0][2], [9, 1, 0], atol=1e-5)  # at a key: its value
    # Between keys 0 and 1: the Hermite curve of the values and the (dt-scaled) out/in tangents, normalized.
    u = 0.5
    p0, p1 = np.array([0, 0, 0, 1.0]), np.array([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])
    m0, m1 = np.array([0, 0, 0.5, 0.0]), np.zeros(4)
    q = (2 * u**3 - 3 * u**2 + 1) * p0 + (u**3 - 2 * u**2 + u) * m0 + (-2 * u**3 + 3 * u**2) * p1 + (u**3 - u**2) * m1
    q /= np.linalg.norm(q)
    angle = 2 * np.arctan2(q[2], q[3])
    np.testing.assert_allclose(
        deform_gltf(cubic, "bend", 0.5)[0][2], [10 - np.sin(angle), 1 + np.cos(angle), 0], atol=1e-5
    )


def test_joints_1_set_and_missing_inverse_bind(tmp_path):
    asset = ws.load_gltf(two_joint_file(tmp_path, joints_1=True, byte_weights=False, with_ibm=False))
    mesh = asset.meshes[0]
    assert mesh.capture.max_influences == 8
    assert mesh.capture.indices[0, :2].tolist() == [0, 1]  # JOINTS_1's influence joined in
    np.testing.assert_allclose(mesh.capture.weights[0, :2], [0.8, 0.2], atol=1e-6)
    np.testing.assert_array_equal(mesh.capture.rest_inverse, np.tile(np.eye(4), (2, 1, 1)))  # identity


def test_bad_gltf_files(tmp_path):
    # A mesh node without a skin is a rigid mesh on its node, not an error.
    rigid = ws.load_gltf(two_joint_file(tmp_path, skin=False, name="noskin.glb"))
    assert [m.skinned for m in rigid.meshes] == [False] and rigid.meshes[0].capture.region_count == 1
    with pytest.raises(ws.WarpSkinError, match="inverseBindMatrices: accessor .* is VEC4, expected MAT4"):
        ws.load_gltf(two_joint_file(tmp_path, ibm_type="VEC4", name="vec4.glb"))
    truncated = tmp_path / "truncated.glb"
    truncated.write_bytes(two_joint_file(tmp_path).read_bytes()[:-40])
    with pytest.raises(ws.WarpSkinError, match="truncated"):
        ws.load_gltf(truncated)
    with pytest.raises(ws.WarpSkinError, match="no such glTF file"):
        ws.load_gltf(tmp_path / "missing.glb")


# --- USD out, CLI --------------------------------------------------------------------------------------
def test_write_usd_reads_back_every_frame(tmp_path):
    pxr = pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    asset = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False))
    mesh = asset.meshes[0].to_mesh()
    frames = [(f, deform_gltf(asset, "bend", (f - 1) / 24.0)[0]) for f in range(1, 50)]
    assert ws.write_usd(tmp_path / "anim.usda", mesh, frames, fps=24.0) == 49
    stage = Usd.Stage.Open(str(tmp_path / "anim.usda"))
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode(), stage.GetTimeCodesPerSecond()) == (1, 49, 24)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    geometry = UsdGeom.Mesh(stage.GetDefaultPrim())
    assert list(geometry.GetFaceVertexIndicesAttr().Get()) == mesh.faces.reshape(-1).tolist()
    for frame, points in frames:
        np.testing.assert_allclose(np.asarray(geometry.GetPointsAttr().Get(frame)), points, atol=1e-6)
    assert pxr


def test_cli_convert_then_deform_matches_the_asset(tmp_path, robot):
    asset, _ = robot
    result = run_cli("convert", ROBOT, "-o", "robot", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "points' weights did not sum to 1 and were renormalized" in result.stdout
    folder = tmp_path / "robot"
    pose = json.loads((folder / "Hand.R_1.Wave.pose.json").read_text())
    assert set(pose["frames"]) >= {"1", "10"}
    result = run_cli(
        "deform",
        "robot/Hand.R_1.ply",
        "--capture",
        "robot/Hand.R_1.capture.json",
        "--pose",
        "robot/Hand.R_1.Wave.pose.json",
        "--frame",
        "10",
        "-o",
        "wave10.ply",
        "--device",
        "cpu",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    hand = next(i for i, m in enumerate(asset.meshes) if m.name == "Hand.R/1")
    expected = deform_gltf(asset, "Wave", 9 / 24.0, device="cpu")[hand]
    np.testing.assert_allclose(ws.load_mesh(tmp_path / "wave10.ply").points, expected, atol=1e-5)


def test_cli_animate_gltf_to_usd_and_ply(tmp_path, robot):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    asset, _ = robot
    result = run_cli(
        "animate",
        ROBOT,
        "--animation",
        "Wave",
        "--fps",
        "12",
        "--frames",
        "1-5",
        "-o",
        "wave.usd",
        "--device",
        "cpu",
        cwd=tmp_path,
    )
    assert result.returncode == 0, result.stderr
    stage = Usd.Stage.Open(str(tmp_path / "wave.usd"))
    # One prim a mesh, in the asset's mesh order, under the default prim.
    prims = [p for p in Usd.PrimRange(stage.GetDefaultPrim()) if p.IsA(UsdGeom.Mesh)]
    assert len(prims) == len(asset.meshes) and len({p.GetName() for p in prims}) == len(prims)
    written = np.concatenate([np.asarray(UsdGeom.Mesh(p).GetPointsAttr().Get(5)) for p in prims])
    np.testing.assert_allclose(written, np.concatenate(deform_gltf(asset, "Wave", 4 / 12.0)), atol=1e-5)
    result = run_cli("animate", ROBOT, "--animation", "Wave", "--frames", "1-2", "-o", "w.$F4.ply", cwd=tmp_path)
    assert result.returncode == 0 and (tmp_path / "w.0002.ply").is_file(), result.stderr
    bad = run_cli("animate", ROBOT, "--animation", "Moonwalk", "-o", "x.usd", cwd=tmp_path)
    assert bad.returncode == 2 and bad.stderr.startswith("warp-skin: error: --animation: no clip 'Moonwalk'")


THREEJS = __import__("helpers").ROOT / "tests" / "data" / "robot_threejs.json"


def test_the_whole_robot_matches_threejs(robot):
    """Every mesh a viewer draws (skinned hands, rigid body parts, the head's morph targets) against
    three.js's own positions (tools/threejs_reference.mjs, three 0.170: GLTFLoader, AnimationMixer,
    getVertexPosition), every 7th point of each, at two clip times."""
    asset, _ = robot
    assert_scene_matches_threejs(asset, THREEJS, meshes=19)


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP", "CUBICSPLINE"])
def test_a_clips_frames_at_once_are_its_frames_one_by_one(tmp_path, interpolation):
    """``node_worlds_at`` (what convert uses: the hierarchy walked once for a clip's frames) gives each
    time's ``node_worlds``, which the tests above check against the spec, before, between, on and past
    the keys."""
    asset = ws.load_gltf(two_joint_file(tmp_path, byte_weights=False, interpolation=interpolation))
    times = np.array([-1.0, 0.0, 0.25, 0.5, 0.99, 1.0, 1.5, 2.0, 7.0])
    at_once = asset.node_worlds_at("bend", times)
    assert at_once.shape == (len(times), len(asset.node_names), 4, 4)
    for k, time in enumerate(times):
        np.testing.assert_array_equal(at_once[k], asset.node_worlds("bend", time))
    # The tip joint turned 90 degrees about z at t = 1 (every interpolation passes through its keys).
    tip = asset.node_worlds("bend", 1.0)[asset.meshes[0].joint_nodes[1]]
    np.testing.assert_allclose(tip[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_repeated_key_times_and_single_keys():
    """A sampler whose key times repeat (a jump) takes the later key from that time on, as a lone time's
    evaluation does; a single key holds everywhere."""
    from warp_skin.io.gltf import _Sampler

    jump = _Sampler(np.array([0.0, 1.0, 1.0, 2.0]), np.array([[0.0], [1.0], [5.0], [6.0]]), "LINEAR", "translation")
    at = np.array([-1.0, 0.5, 0.999, 1.0, 1.5, 2.0, 3.0])
    np.testing.assert_allclose(jump.evaluate_at(at)[:, 0], [0.0, 0.5, 0.999, 5.0, 5.5, 6.0, 6.0])
    np.testing.assert_array_equal(jump.evaluate_at(at), np.stack([jump.evaluate(t) for t in at]))
    lone = _Sampler(np.array([0.5]), np.array([[0.0, 0.0, 2.0, 0.0]]), "LINEAR", "rotation")
    np.testing.assert_array_equal(lone.evaluate_at(np.array([0.0, 9.0])), [[0, 0, 1, 0], [0, 0, 1, 0]])
