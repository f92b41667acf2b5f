"""A run's summaries are part of its artifact: ``drive``, ``sim`` and ``sim-report`` killed at
each rename of their set of files leave the old complete set or (once the next reader has
finished the commit) the new complete set, never an artifact beside another run's summaries.

The driver ends the process at the N-th rename onto one of the set's files (tests/faults/driver.py).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from stages.io.artifacts import open_artifact
from stages.io.file_set import commit_path
from tests.conftest import write_hand_made_sim

DRIVER = Path(__file__).with_name("driver.py")
SIM = ["sim", "--town", "9", "--episodes", "1", "--route-m", "100"]


def _run(args: list[object], exit_at: str | None = None) -> subprocess.CompletedProcess:
    env = dict(os.environ, COLUMNS="200", OMP_NUM_THREADS="1")
    if exit_at is not None:
        env["OCCPLAN_FAULT_EXIT_AT"] = exit_at
    return subprocess.run([sys.executable, str(DRIVER), *map(str, args)], capture_output=True, text=True, env=env,
                          timeout=600)  # fmt: skip


def _ok(args: list[object]) -> None:
    p = _run(args)
    assert p.returncode == 0, p.stderr[-3000:]


def _bytes(files: list[Path]) -> list[bytes | None]:
    return [f.read_bytes() if f.exists() else None for f in files]


def _killed_then_read(args: list[object], files: list[Path], schema: str | None, limit: int) -> str:
    """Run ``args`` (which replace ``files``, an old complete set) killed at the ``limit``-th rename
    onto the set; let a reader finish what the kill left; return 'old' or 'new' (each file agrees)."""
    old = _bytes(files)
    p = _run(args, exit_at=f"{limit}:{files[0].stem}.")
    assert p.returncode == 137, f"the run finished before rename {limit}: {p.stderr[-2000:]}"
    if schema is not None:
        with open_artifact(files[0], schema):  # what a reader does first: finish a committed set
            pass
    else:  # a set of text files: the next run of the command finishes it; here the same step, by hand
        from stages.io.file_set import recover_files

        recover_files(files[0])
    assert not commit_path(files[0]).exists()
    now = _bytes(files)
    same = [a == b for a, b in zip(old, now, strict=True)]
    assert all(same) or not any(same), f"killed at rename {limit}: a set of two runs {same}"
    assert all(b is not None for b in now)
    return "old" if all(same) else "new"


def _summary_beside_is_the_artifacts(out: Path) -> None:
    """The figures in OUT.json are those the artifact itself holds (``summary`` attribute)."""
    with h5py.File(out, "r") as f:
        inside = json.loads(f.attrs["summary"])
    beside = json.loads(out.with_suffix(".json").read_text())
    beside = beside.get("summary", {k: v for k, v in beside.items() if k not in ("row", "town")})
    assert beside == inside, "the JSON beside the artifact is another run's"


def test_a_killed_drive_leaves_its_old_set_or_its_new_one(tmp_path, tiny_frames):
    out = tmp_path / "d.h5"
    files = [out, out.with_suffix(".md"), out.with_suffix(".json")]
    base = ["drive", "--frames", tiny_frames, "--split", "all", "--out", out]
    _ok([*base, "--last", "5"])
    seen = []
    # Renames onto the set: the artifact into its staging name, the commit record, then h5, md, json.
    for limit in (2, 3, 4):
        kept = tmp_path / f"kept{limit}"
        kept.mkdir()
        for f in files:
            shutil.copy(f, kept / f.name)
        seen.append(_killed_then_read([*base, "--force"], files, "occplan.drive", limit))
        assert json.loads(out.with_suffix(".json").read_text())["params"]["last"] == (5 if seen[-1] == "old" else None)
        _summary_beside_is_the_artifacts(out)
        for f in files:
            shutil.copy(kept / f.name, f)  # the old set again for the next kill
    assert seen == ["old", "new", "new"]


def test_a_killed_sim_leaves_its_artifact_with_its_own_summaries(tmp_path):
    """Killed between the artifact's rename and its summaries' (the window where a plain write
    left an .h5 without summaries, or beside the old run's): the new set, once read."""
    out = tmp_path / "ol.h5"
    files = [out, out.with_suffix(".md"), out.with_suffix(".json")]
    write_hand_made_sim(out)  # an older run's set (hand-made: a real one costs a town's episode)
    out.with_suffix(".md").write_text("the older run's table")
    out.with_suffix(".json").write_text('{"older": true}')
    assert _killed_then_read([*SIM, "--first-seed", "1", "--force", "--out", out], files, "occplan.sim", 4) == "new"
    _summary_beside_is_the_artifacts(out)
    with h5py.File(out, "r") as f:
        assert json.loads(f.attrs["params"])["first_seed"] == 1


@pytest.mark.parametrize("limit", [1, 2, 3])
def test_a_killed_sim_report_leaves_its_old_pair_or_its_new_one(tmp_path, limit):
    runs = [tmp_path / "ol.h5", tmp_path / "gt.h5"]
    write_hand_made_sim(runs[0], "OL")
    write_hand_made_sim(runs[1], "GT")
    out = tmp_path / "closed_loop.md"
    files = [out, out.with_suffix(".json")]
    _ok(["sim-report", runs[0], "--out", out])
    # Renames onto the pair: the commit record, the table, its JSON.
    state = _killed_then_read(["sim-report", *runs, "--out", out, "--force"], files, None, limit)
    assert state == ("old" if limit == 1 else "new")
    assert len(json.loads(out.with_suffix(".json").read_text())["rows"]) == (1 if state == "old" else 2)
