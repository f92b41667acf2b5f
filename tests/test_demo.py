"""`make demo`, the README's first command, end to end on a small town: a broken demo fails CI.

The make target itself runs (its commands, in its order), with a 300-frame town instead of
1,200 and its outputs in a temporary folder; the tables it prints must read at 80 columns.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_demo_runs_end_to_end_on_a_small_town(tmp_path):
    stamp = tmp_path / "installed"
    stamp.touch()  # the environment is the one running this test: the install step is up to date
    demo, results = tmp_path / "demo", tmp_path / "results"
    env = {**os.environ, "COLUMNS": "80", "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        ["make", "-C", str(ROOT), "demo", f"STAMP={stamp}", f"BIN={Path(sys.executable).parent}", f"DEMO={demo}",
         "DEMO_FRAMES=300", f"DEMO_RESULTS={results}"],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    for name in ("seq00_turn0.png", "seq00_turn0_plan.png", "table1.md", "table2.md", "score.h5"):
        assert (results / name).stat().st_size > 100, name
    assert (results / "seq00_turn0_plan.png").read_bytes()[:4] == b"\x89PNG"
    assert "Table 1, headline" in out and "class fractions" in out
    assert "…" not in out, [line for line in out.splitlines() if "…" in line]
