"""glTF as the web ships it: Draco, meshopt and quantized files, embedded buffers, required extensions.

References: three.js's own positions for the shared RobotExpressive files the owners' tools compressed
(gltf-pipeline for Draco, gltfpack for meshopt and quantization; tools/threejs_reference.mjs with
DRACOLoader and MeshoptDecoder), and, for files encoded here, the same skin written uncompressed.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import ROOT, SHARED_ASSETS, assert_one_line_error, assert_scene_matches_threejs, run_cli, shared_asset

import warp_skin as ws
from warp_skin.pipeline.animation import deform_gltf

pygltflib = pytest.importorskip("pygltflib", reason="pygltflib is not installed (the gltf extra)")
from gltf_files import arm_file  # noqa: E402

COMPRESSED = SHARED_ASSETS / "compressed"
REFERENCES = ROOT / "tests" / "data"


@pytest.mark.parametrize(
    ("kind", "module", "extra"),
    [("draco", "DracoPy", "draco"), ("meshopt", "meshopt", "gltf"), ("quantized", "pygltflib", "gltf")],
)
def test_compressed_robot_matches_threejs(kind, module, extra):
    """Every mesh of the compressed robot, deformed at two clip times, against three.js on the same file
    (gltfpack merges meshes into 14 node meshes and resamples clips: each file has its own reference).

    gltfpack stores rotation keys as normalized int16, whose length is 1 only to about 3e-5. We normalize
    each key and each slerp as the glTF spec's unit quaternions are; three.js composes the key as it
    decodes, so its joints also scale by |q|^2. The difference measured here is 5.3e-5 of the scene;
    with three.js's unnormalized composition ours agrees to 8e-6. Hence 1e-4 for gltfpack's files."""
    path = shared_asset(COMPRESSED / f"RobotExpressive_{kind}.glb", module, extra)
    asset = ws.load_gltf(path)
    tolerance = 2e-5 if kind == "draco" else 1e-4
    assert_scene_matches_threejs(asset, REFERENCES / f"robot_{kind}_threejs.json", meshes=19, tolerance=tolerance)
    points = np.concatenate([m.rest_points for m in asset.meshes])
    assert np.abs(points).max() > 0  # never zeros for data that did not decode


def test_quantized_rest_matrices_are_not_singular():
    """gltfpack folds the position scale into the inverse bind matrices (det ~1e-17): a scale-free test."""
    asset = ws.load_gltf(shared_asset(COMPRESSED / "RobotExpressive_quantized.glb", "pygltflib", "gltf"))
    skinned = [m for m in asset.meshes if m.skinned]
    assert skinned and abs(np.linalg.det(skinned[0].capture.rest_inverse[0, :3, :3])) < 1e-12


def _bent(path):
    asset = ws.load_gltf(path)
    return asset, deform_gltf(asset, "bend", 0.6, device="cpu")[0]


def _rotated(faces):
    """Each triangle rotated to start at its smallest corner."""
    first = np.argmin(faces, axis=1)[:, None]
    return np.take_along_axis(faces, (first + np.arange(3)) % 3, axis=1)


@pytest.mark.parametrize("compression", ["draco", "meshopt"])
def test_files_we_compress_deform_as_their_source(tmp_path, compression):
    """The demo arm written plain and compressed (DracoPy's and meshoptimizer's encoders): the same points
    (meshopt is lossless; Draco's 16-bit positions within their quantization step) and the same bend."""
    pytest.importorskip({"draco": "DracoPy", "meshopt": "meshopt"}[compression])
    plain, expected = _bent(arm_file(tmp_path / "plain.glb"))
    packed, ours = _bent(arm_file(tmp_path / f"{compression}.glb", compression=compression))
    mesh, source = packed.meshes[0], plain.meshes[0]
    # meshopt's index codec may rotate a triangle's corners (keeping its winding): compared rotated alike.
    np.testing.assert_array_equal(_rotated(mesh.faces), _rotated(source.faces))
    np.testing.assert_array_equal(mesh.capture.indices, source.capture.indices)
    np.testing.assert_allclose(mesh.capture.weights, source.capture.weights, atol=1e-7)
    size = np.ptp(source.rest_points, axis=0).max()
    step = 0.0 if compression == "meshopt" else size / 2**16
    np.testing.assert_allclose(mesh.rest_points, source.rest_points, atol=step + 1e-7)
    np.testing.assert_allclose(ours, expected, atol=2 * step + 1e-6)
    assert np.abs(ours - mesh.rest_points).max() > 0.1 * size  # the bend moved the forearm


@pytest.mark.parametrize("media_type", ["application/gltf-buffer", "application/octet-stream", "application/x-unknown"])
def test_embedded_buffers_of_any_media_type(tmp_path, media_type):
    """A .gltf whose buffer is a base64 data URI (the Khronos glTF-Embedded samples use
    application/gltf-buffer) reads as the same skin as the .glb."""
    _, expected = _bent(arm_file(tmp_path / "arm.glb"))
    _, ours = _bent(arm_file(tmp_path / "arm.gltf", embedded=media_type))
    np.testing.assert_array_equal(ours, expected)


def test_a_percent_encoded_data_uri(tmp_path):
    from warp_skin.io.gltf_data import decode_data_uri

    assert decode_data_uri("data:application/octet-stream,%00%01AB", "x") == b"\x00\x01AB"
    assert decode_data_uri("data:;base64,AAEC", "x") == b"\x00\x01\x02"
    with pytest.raises(ws.FileFormatError, match="x: a data URI with no ','"):
        decode_data_uri("data:application/gltf-buffer;base64", "x")


@pytest.mark.parametrize("name", ["EXT_mesh_gpu_instancing", "KHR_animation_pointer", "ACME_warp"])
def test_an_unread_required_extension_is_refused_by_name(tmp_path, name):
    path = arm_file(tmp_path / "arm.glb", required=(name,))
    with pytest.raises(ws.FileFormatError, match=f"arm.glb: requires glTF extension {name}, which warp_skin does not"):
        ws.load_gltf(path)
    result = run_cli("animate", path, "--animation", "bend", "--frames", "1-2", "-o", "o.$F4.ply", cwd=tmp_path)
    assert_one_line_error(result, f"arm.glb: requires glTF extension {name}, which warp_skin does not read")
    assert not list(tmp_path.glob("o.*"))


def test_material_and_texture_extensions_are_let_through(tmp_path):
    """Required extensions of materials and textures move no point: the skin reads as without them."""
    _, expected = _bent(arm_file(tmp_path / "a.glb"))
    _, ours = _bent(arm_file(tmp_path / "b.glb", required=("KHR_texture_basisu", "KHR_materials_emissive_strength")))
    np.testing.assert_array_equal(ours, expected)


def test_a_missing_decoder_is_a_one_line_install_hint(tmp_path, monkeypatch):
    """Without DracoPy a Draco file with no fallback is refused naming the extra, never read as zeros or
    as damage."""
    pytest.importorskip("DracoPy")
    path = arm_file(tmp_path / "arm.glb", compression="draco")
    import sys

    monkeypatch.setitem(sys.modules, "DracoPy", None)  # import DracoPy now raises ImportError
    with pytest.raises(
        ws.MissingPackageError,
        match=r"KHR_draco_mesh_compression glTF files need DracoPy: pip install 'warp-skin\[draco\]'",
    ):
        ws.load_gltf(path)


def test_a_meshopt_view_with_a_data_less_fallback_needs_the_decoder(tmp_path, monkeypatch):
    pytest.importorskip("meshopt")
    path = arm_file(tmp_path / "arm.glb", compression="meshopt")
    import sys

    monkeypatch.setitem(sys.modules, "meshopt", None)
    with pytest.raises(ws.MissingPackageError, match=r"EXT_meshopt_compression glTF files need meshopt"):
        ws.load_gltf(path)


def test_corrupt_compressed_data_is_named(tmp_path):
    pytest.importorskip("DracoPy")
    path = arm_file(tmp_path / "arm.glb", compression="draco")
    gltf = pygltflib.GLTF2().load(str(path))
    view = gltf.bufferViews[gltf.meshes[0].primitives[0].extensions["KHR_draco_mesh_compression"]["bufferView"]]
    blob = bytearray(gltf.binary_blob())
    blob[view.byteOffset + 8 : view.byteOffset + view.byteLength] = bytes(view.byteLength - 8)
    gltf.set_binary_blob(bytes(blob))
    gltf.save_binary(str(tmp_path / "bad.glb"))
    with pytest.raises(
        ws.FileFormatError, match=r"bad.glb: mesh 'arm' \(KHR_draco_mesh_compression\): does not decode"
    ):
        ws.load_gltf(tmp_path / "bad.glb")


def test_joints_1_and_weights_1_give_eight_influences(tmp_path):
    """More than four influences (JOINTS_1 / WEIGHTS_1): all eight read, heaviest first."""
    from gltf_files import two_joint_file

    asset = ws.load_gltf(two_joint_file(tmp_path, joints_1=True, byte_weights=False))
    capture = asset.meshes[0].capture
    assert capture.indices.shape[1] == 8
    # Point 0: joint 0 at 1.0 and joint 1 at 0.25 (JOINTS_1), normalized to 0.8 / 0.2.
    used = capture.indices[0] >= 0
    np.testing.assert_allclose(sorted(capture.weights[0][used])[::-1], [0.8, 0.2], atol=1e-6)


def test_asset_deform_as_the_spec_names_it():
    """SPEC section 7: ``ws.load_gltf(path).deform(animation, time)`` -> one (N, 3) array a mesh."""
    asset = ws.load_gltf(shared_asset(SHARED_ASSETS / "RobotExpressive.glb", "pygltflib", "gltf"))
    frames = asset.deform("Wave", 0.5)
    expected = deform_gltf(asset, "Wave", 0.5)
    assert len(frames) == len(asset.meshes)
    for ours, theirs in zip(frames, expected, strict=True):
        np.testing.assert_array_equal(ours, theirs)
