"""Every snippet and command of the README runs as written, after the quick start's first command.

The quick start's own two commands (a fresh virtual environment each) are checked by hand and by CI;
here its main job, ``python examples/deform_arm.py --output-dir out/arm``, makes the files the snippets use,
in a fresh folder that stands for the checkout: a link to the repository's ``examples`` in it and a link
to the shared test assets beside it (``../shared``, as beside a checkout), so that asset paths run as
written. ``warp-skin`` lines run through this Python (``python -m warp_skin.cli``). Blocks that use
``RobotExpressive.glb`` get the shared test asset linked in, and are skipped where it is missing; blocks
that use ``../shared/assets`` files are skipped where those are missing.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys

import pytest
from helpers import ROBOT, ROOT, SHARED_ASSETS

README = (ROOT / "README.md").read_text(encoding="utf-8")


def blocks(language: str) -> list[str]:
    """The README's fenced blocks of one language, outside the quick start."""
    body = README.split("## Quick start", 1)[1].split("\n## ", 1)[1]
    return re.findall(rf"```{language}\n(.*?)```", body, flags=re.S)


@pytest.fixture(scope="module")
def after_quick_start(tmp_path_factory):
    folder = tmp_path_factory.mktemp("readme") / "checkout"
    folder.mkdir()
    (folder / "examples").symlink_to(ROOT / "examples")
    if SHARED_ASSETS.parent.is_dir():
        (folder.parent / "shared").symlink_to(SHARED_ASSETS.parent)
    result = subprocess.run(
        [sys.executable, "examples/deform_arm.py", "--output-dir", "out/arm"],
        cwd=folder,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    return folder


def needs_robot(text: str, folder) -> None:
    for asset in re.findall(r"\.\./shared/assets/[\w./-]+", text):
        if not (folder / asset).exists():
            pytest.skip(f"{asset} is not here (the shared test assets beside the checkout)")
        if asset.endswith(".sc"):
            pytest.importorskip("blosc", reason="the houdini extra (blosc) is not installed")
    if "RobotExpressive.glb" in text:
        pytest.importorskip("pygltflib", reason="the gltf extra is not installed")
        if not ROBOT.is_file():
            pytest.skip(f"{ROBOT} is not here")
        if not (folder / "RobotExpressive.glb").exists():
            (folder / "RobotExpressive.glb").symlink_to(ROBOT)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_python_snippet_runs(after_quick_start, index):
    code = blocks("python")[index]
    needs_robot(code, after_quick_start)
    if "write_usd" in code or "usd" in code:
        pytest.importorskip("pxr", reason="usd-core is not installed")
    for asset in re.findall(r"\.\./shared/assets/[\w./-]+", code):
        if not (after_quick_start / asset).exists():
            pytest.skip(f"{asset} is not here")
    result = subprocess.run([sys.executable, "-c", code], cwd=after_quick_start, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def command_lines() -> list[str]:
    return [line for block in blocks("bash") for line in block.splitlines() if line.startswith("warp-skin ")]


@pytest.mark.slow
@pytest.mark.parametrize("line", command_lines())
def test_command_runs(after_quick_start, line):
    needs_robot(line, after_quick_start)
    if re.search(r"\.usd[acz]?\b", line):
        pytest.importorskip("pxr", reason="usd-core is not installed")
    if line.rstrip().endswith(".abc"):
        pytest.importorskip("alembic3d", reason="alembic3d is not installed (the alembic extra)")
    arguments = shlex.split(line)[1:]
    result = subprocess.run(
        [sys.executable, "-m", "warp_skin.cli", *arguments], cwd=after_quick_start, capture_output=True, text=True
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith(("warp-skin: ", "capture", "geometry", "scene")), result.stdout


def test_the_readme_has_its_snippets():
    # The two quick-start commands, then Python, command-line and rig-file blocks below them; each of
    # those runs in a test of its own below (however many the README holds).
    assert README.count("```bash") >= 2 and blocks("python") and command_lines()
