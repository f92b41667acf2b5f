"""Hash of what the reproduce run on the test fixture writes, with the timing figures taken out.

Runs ``occplan reproduce`` on the tests' tiny configuration (tests/test_reproduce.py) in a fresh
folder with fixed threads, then prints one SHA-256 per results table (JSON) after deleting every
key that measures time (FPS, latency, over-budget share). The same hashes before and after a
change of the code mean that the change left the numerics alone.

    python bench/fixture_tables_hash.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ARGS = ["reproduce", "--preset", "quick", "--synth-frames", "40", "--heldout-frames", "30", "--azimuth-res-deg", "1.0",
        "--size-px", "128", "--m-per-px", "0.8", "--epochs", "1", "--device", "cpu", "--workers", "1",
        "--fps-runs", "3"]  # fmt: skip
TIMING_WORDS = ("fps", "latency", "over_budget", "_ms", "seconds")


def _strip(value: object) -> object:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if not any(w in k.lower() for w in TIMING_WORDS)}
    if isinstance(value, list):
        return [_strip(v) for v in value]
    return value


def table_hashes(results: Path) -> dict[str, str]:
    """{file name: SHA-256 of its JSON without timing keys} for every JSON table in ``results``."""
    out = {}
    for path in sorted(results.glob("*.json")):
        text = json.dumps(_strip(json.loads(path.read_text())), sort_keys=True)
        out[path.name] = hashlib.sha256(text.encode()).hexdigest()[:16]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="Run in this folder and keep it (default: a temporary one).")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="occplan-fixture-"))
    work.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "COLUMNS": "200"}
    subprocess.run([sys.executable, "-m", "occplan_cli", *ARGS], cwd=work, env=env, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip
    hashes = table_hashes(work / "results")
    for name, digest in hashes.items():
        print(f"{digest}  {name}")
    combined = hashlib.sha256("".join(hashes.values()).encode()).hexdigest()[:16]
    print(f"{combined}  (all tables)")


if __name__ == "__main__":
    main()
