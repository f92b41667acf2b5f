"""`make demo`, the README's first command, end to end on a shorter street: a broken demo fails CI.

The make target itself runs (its commands, in its order) with the released weights of
``weights/``, on 300 frames of the held-out sequence instead of 600 and a shorter closed-loop
route, its outputs in a temporary folder; the tables it prints must read at 80 columns.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).parents[1]


@pytest.mark.skipif(shutil.which("make") is None, reason="needs make")
def test_make_demo_runs_the_product_end_to_end_on_a_short_street(tmp_path):
    import imageio_ffmpeg

    stamp = tmp_path / "installed"
    stamp.touch()  # the environment is the one running this test: the install step is up to date
    demo, results = tmp_path / "demo", tmp_path / "results"
    env = {**os.environ, "COLUMNS": "80", "OMP_NUM_THREADS": "2"}
    res = subprocess.run(
        ["make", "-C", str(ROOT), "demo", f"STAMP={stamp}", f"BIN={Path(sys.executable).parent}", f"DEMO={demo}",
         "DEMO_FRAMES=300", "DEMO_ROUTE_M=100", f"DEMO_RESULTS={results}"],
        capture_output=True, text=True, env=env, timeout=900,
    )  # fmt: skip
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-4000:]
    for name in ("table1.md", "table2.md", "score.h5", "turn0.png", "figure1.png", "sim.mp4"):
        assert (results / name).stat().st_size > 100, name
    assert (results / "turn0.png").read_bytes()[:4] == b"\x89PNG"
    table1 = (results / "table1.md").read_text()
    for row in ("| OL |", "| Ours |", "| Ours, risk-aware |", "| GT |"):
        assert row in table1, row
    # The released Ours inpainted the street: a sequence it never trained on, so no warning.
    printed = " ".join(out.split())
    assert re.search(r"inpainted \d{3} frames", printed) and "warning:" not in out, printed[-3000:]
    assert "Compliant" in printed and "Ahead #" in printed and "safe commitment" in printed
    assert "demo outputs:" in out and "next:" in out
    assert "…" not in out, [line for line in out.splitlines() if "…" in line]
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(results / "sim.mp4")],
                           capture_output=True, text=True)  # fmt: skip
    stream = next(line for line in probe.stderr.splitlines() if "Video:" in line)
    assert "h264" in stream and "yuv420p" in stream, stream
