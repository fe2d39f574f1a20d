"""Every kernel the CUDA paths launch compiles for CUDA, even on a machine without a GPU.

Warp's wheel bundles NVRTC, so CUDA code generation and compilation (an sm_90 cubin: H100, H200) can be
checked anywhere: a kernel whose CUDA-only branches (``row_layout``, shared-memory tiles) break fails here
on the CPU CI, not first on a user's GPU. Whether the compiled kernels compute the right thing is what
the device-parametrized reference tests check on CUDA.

The cubins go to a folder in Warp's kernel cache, named by each module's content hash: a kernel that
compiled before (this Warp version, this source) is found there and not compiled again, and a changed
kernel has a new hash, so it is always compiled anew. The first run takes about 25 s; later ones, 1 s.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from warp_skin import _runtime
from warp_skin.device import skinning, vectors

ARCH = 90


@pytest.fixture(scope="module")
def cubin_dir(nvrtc):
    folder = Path(nvrtc.config.kernel_cache_dir) / f"warp_skin_aot_sm{ARCH}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


@pytest.fixture(scope="module")
def nvrtc():
    wp = _runtime.init_warp()
    runtime = sys.modules["warp._src.context"].runtime
    if not runtime.is_cuda_enabled or ARCH not in runtime.nvrtc_supported_archs:
        pytest.skip(f"this Warp build cannot compile for sm_{ARCH} (no CUDA or no NVRTC)")
    return wp


def staged_variants():
    """The staged kernel's layouts that the package picks for a few (R, poses, points)."""
    layouts = {
        skinning.staged_layout(r, p, n)
        for r, p, n in [(64, 1, 1_000_000), (64, 1, 16_000_000), (64, 64, 1_000_000), (200, 3, 5000), (500, 1, 10)]
    }
    return [(k, True, grouped, *layout) for layout in sorted(layouts) for k, grouped in ((4, False), (16, True))]


CASES = [
    ("gather, linear", skinning.skin_points_linear_kernel, (4, True, False, True, True, ("uint8", "float32"))),
    ("gather, linear, grouped, taped", skinning.skin_points_linear_kernel, (8, False, True, False, True)),
    (
        "gather, linear, unorm16",
        skinning.skin_points_linear_kernel,
        (4, True, False, True, True, ("uint16", "unorm16")),
    ),  # noqa: E501
    ("gather, dual quaternion", skinning.skin_points_kernel, (4, skinning.METHOD_DUAL_QUATERNION, True, False)),
    ("gather, blend", skinning.skin_points_kernel, (4, skinning.METHOD_BLEND, True, True, ("uint8", "float16"))),
    ("vectors", vectors.deform_vectors_kernel, (4, skinning.METHOD_DUAL_QUATERNION, True)),
    ("points and normals, rows", vectors.skin_points_normals_linear_kernel, (4, True, False, True, True)),
    (
        "points and normals, grouped, mat44",
        vectors.skin_points_normals_linear_kernel,
        (2, False, True, False, False, ("uint16", "unorm16")),
    ),
    ("quaternions", vectors.deform_quaternions_kernel, (4, skinning.METHOD_LINEAR, True)),
] + [(f"staged {args}", skinning.skin_points_staged_kernel, args) for args in staged_variants()]


@pytest.mark.parametrize("factory, args", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_kernel_compiles_for_cuda(nvrtc, cubin_dir, factory, args):
    kernel = factory(*args)
    artifacts = nvrtc.compile_aot_module(kernel.module, arch=ARCH, module_dir=cubin_dir, use_ptx=False)
    assert [path.name.endswith(f".sm{ARCH}.cubin") and path.stat().st_size > 0 for path in artifacts] == [True]


FEATURE_MODULES = {
    "warp_skin.device.skinning": "blend matrices, dual quaternions, the fitting loss",
    "warp_skin.device.shapes": "blend shape target weights and offsets",
    "warp_skin.device.mush": "Delta Mush smoothing, face normals, frames",
    "warp_skin.device.capturing": "Capture SOP and Capture Proximity weights",
    "warp_skin.device.weights": "the Laplacian step, the hash-grid nearest point, the closest point on a wp.Mesh",
    "warp_skin.decomposition.bones": "the decomposition: bone fits, each point's weight solve, reconstruction",
}


@pytest.mark.parametrize("module", sorted(FEATURE_MODULES))
def test_each_feature_modules_plain_kernels_compile_for_cuda(nvrtc, cubin_dir, module):
    # The plain @wp.kernel functions of a feature module: one Warp module named as the Python module.
    importlib.import_module(module)  # defines the module's kernels
    artifacts = nvrtc.compile_aot_module(module, arch=ARCH, module_dir=cubin_dir, use_ptx=False)
    assert [path.name.endswith(f".sm{ARCH}.cubin") and path.stat().st_size > 0 for path in artifacts] == [True]
