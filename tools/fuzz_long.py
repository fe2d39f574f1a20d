"""Long fuzz runs of every reader: tests/test_fuzz.py's hypothesis fuzzers, seed after seed, until each
reader's time budget is spent, readers in parallel processes.

Each round is one pytest run of one fuzzer with ``HYPOTHESIS_PROFILE=long`` (20,000 inputs) and a fresh
``--hypothesis-seed``; a reader's rounds go on until its minutes are up. The table at the end gives, per
reader, the rounds, the inputs tried, the minutes spent and the failures; a failing round's output is
kept in ``--log-dir`` (hypothesis prints the shrunk failing input, and keeps it in ``.hypothesis/``, so
a plain ``pytest tests/test_fuzz.py`` replays it).

    python tools/fuzz_long.py --minutes 30 --jobs 2          # every reader, 30 minutes each
    python tools/fuzz_long.py --minutes 5 --readers capture_json shapes_json
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
READERS = {
    "capture_json": "test_capture_json",
    "pose_json": "test_pose_json",
    "rig_json": "test_rig_json",
    "shapes_json": "test_shapes_json",
    "obj": "test_mesh_files[obj]",
    "ply": "test_mesh_files[ply]",
    "geo": "test_mesh_files[geo]",
    "bgeo": "test_mesh_files[bgeo]",
    "bgeo_sc_sample": "test_houdini_sample_bgeo_sc",
    "gltf_morph": "test_gltf_with_morph_targets",
}
INPUTS_A_ROUND = 20_000  # the "long" profile's max_examples


def fuzz(reader: str, minutes: float, log_dir: Path, first_seed: int) -> dict:
    """Rounds of one reader's fuzzer until ``minutes`` are spent."""
    test = f"tests/test_fuzz.py::{READERS[reader]}"
    environment = {**os.environ, "HYPOTHESIS_PROFILE": "long"}
    start, rounds, failures, skipped = time.monotonic(), 0, 0, False
    seed = first_seed
    while time.monotonic() - start < minutes * 60:
        result = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", test, f"--hypothesis-seed={seed}"],
            cwd=ROOT,
            env=environment,
            capture_output=True,
            text=True,
        )
        if "skipped" in result.stdout and "passed" not in result.stdout:
            skipped = True  # its extra or asset is missing here
            break
        rounds += 1
        if result.returncode != 0:
            failures += 1
            (log_dir / f"{reader}.seed{seed}.log").write_text(result.stdout + result.stderr)
        seed += 1
    row = {
        "reader": reader,
        "rounds": rounds,
        "inputs": rounds * INPUTS_A_ROUND,
        "minutes": (time.monotonic() - start) / 60,
        "failures": failures,
        "skipped": skipped,
    }
    # A line as each reader ends, so a run cut short still tells what its finished readers did.
    print(f"done: {row}", flush=True)
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0, help="minutes a reader (default 30)")
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="readers fuzzed at once")
    parser.add_argument("--readers", nargs="+", default=list(READERS), choices=list(READERS))
    parser.add_argument("--log-dir", default="fuzz-logs", help="where failing rounds' output goes")
    parser.add_argument("--seed", type=int, default=1, help="the first seed (each round takes the next)")
    args = parser.parse_args()
    log_dir = Path(args.log_dir)
    log_dir.mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [
            pool.submit(fuzz, reader, args.minutes, log_dir, args.seed + 1000 * i)
            for i, reader in enumerate(args.readers)
        ]
        rows = [future.result() for future in futures]
    print(f"{'reader':>16} | {'rounds':>6} | {'inputs':>9} | {'minutes':>7} | failures")
    for row in rows:
        note = " (skipped: extra or asset missing)" if row["skipped"] else ""
        print(
            f"{row['reader']:>16} | {row['rounds']:>6} | {row['inputs']:>9,} | {row['minutes']:7.1f} | "
            f"{row['failures']}{note}"
        )
    if any(row["failures"] for row in rows):
        print(f"failing rounds' output: {log_dir}/")
        sys.exit(1)


if __name__ == "__main__":
    main()
