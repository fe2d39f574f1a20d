"""The benchmarks the README names for caches and the compute path run, at a small size: the README's
commands run them at full size (minutes each), which no test does."""

from __future__ import annotations

import re
import subprocess
import sys

import pytest
from helpers import ROBOT, ROOT, shared_asset


def run_benchmark(*args: str) -> str:
    result = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert result.returncode == 0, result.stderr[-2000:]
    return result.stdout


@pytest.mark.slow
def test_bench_bake_prints_a_row_a_format():
    pytest.importorskip("pxr", reason="usd-core is not installed (the usd extra)")
    pytest.importorskip("blosc", reason="blosc is not installed (the houdini extra)")
    pytest.importorskip("alembic3d", reason="alembic3d is not installed (the alembic extra)")
    out = run_benchmark("benchmarks/bench_bake.py", "--points", "3000", "--frames", "3", "--repeats", "1")
    for suffix in ("ply", "bgeo.sc", "usdc", "abc", "obj"):
        row = re.search(rf"^\s*{re.escape(suffix)} \|(.*)$", out, flags=re.M)
        assert row, f"no {suffix} row in:\n{out}"
        cells = [cell.strip() for cell in row.group(1).split("|")]
        # (At 3,000 points a frame's seconds may print as 0.0000.)
        assert len(cells) == 10 and all(float(cells[i]) > 0 for i in (0, 7)), row.group(0)
        assert all(float(cells[i]) >= 0 for i in (1, 3, 4)), row.group(0)


@pytest.mark.slow
def test_bench_compute_prints_every_row():
    out = run_benchmark("benchmarks/bench_compute.py", "--points", "3000", "--frames", "16", "--repeats", "1")
    names = ["points only", "2 kernels", "one pass", "normals, default", "normals off |", "normals on |"]
    names += ["normals off, reused |", "normals on, reused |"]
    names += [f"normals {n}{r}, steady" for r in ("", ", reused") for n in ("off", "on")]
    # (On CUDA four more rows, "..., Warp out", time the kernels without the copies to the host.)
    rows = [line for line in out.splitlines() if any(name in line for name in names) and "Warp out" not in line]
    assert len(rows) == len(names), out
    assert all(float(row.split("|")[2]) > 0 for row in rows), out


@pytest.mark.slow
def test_bench_convert_prints_every_row():
    robot = str(shared_asset(ROBOT, "pygltflib", "gltf"))
    out = run_benchmark("benchmarks/bench_convert.py", "--asset", robot, "--clips", "1", "--repeats", "1")
    names = ["warp-skin convert", "per mesh and frame", "per clip", "pose files"]
    rows = [line for line in out.splitlines() if "|" in line and any(name in line for name in names)]
    assert len(rows) == len(names) and all(float(row.split("|")[1]) > 0 for row in rows), out
    assert re.search(r"poses per clip: \d+x faster", out), out


def test_bench_decompose_prints_ours_and_dem_bones():
    pytest.importorskip("py_dem_bones", reason="py-dem-bones is not installed (the test extra)")
    out = run_benchmark("benchmarks/bench_decompose.py", "--rings", "30", "--segments", "12", "--frames", "6",
                        "--bones", "3")  # fmt: skip
    assert "warp_skin decompose, 30 rounds" in out and "Dem Bones (py-dem-bones), 30 iterations" in out
    assert "x Dem Bones" in out


@pytest.mark.slow
def test_bench_scene_prints_both_routes_a_device():
    robot = str(shared_asset(ROBOT, "pygltflib", "gltf"))
    out = run_benchmark("benchmarks/bench_scene.py", "--asset", robot, "--devices", "cpu", "--repeats", "1",
                        "--warmup", "0")  # fmt: skip
    rows = [line for line in out.splitlines() if line.strip().startswith("cpu |")]
    assert len(rows) == 2 and all(float(row.split("|")[-1].strip().rstrip("x")) > 0 for row in rows), out


@pytest.mark.slow
def test_bench_frames_runs_in_process_and_on_a_local_cluster():
    pytest.importorskip("dask.distributed", reason="Dask is not installed (the cluster extra)")
    out = run_benchmark("benchmarks/bench_frames.py", "--points", "2000", "--frames", "4")
    assert "in-process end to end" in out and "Dask local:2" in out, out
