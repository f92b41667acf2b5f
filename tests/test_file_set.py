"""A set of files written as one artifact (stages.io.file_set): the old complete set or the new one.

The kill tests run a small writer in a subprocess whose ``os.replace`` ends the process
(``os._exit``, as SIGKILL would: no clean-up runs) at its n-th call, for every n, so every
moment between two renames is struck once.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from stages.core.errors import InputError
from stages.io.file_set import commit_path, recover_files, staged_files, summary_set

WRITER = """
import os, sys
from pathlib import Path
from stages.io.file_set import staged_files

limit, calls = int(sys.argv[2]), [0]
real = os.replace

def replace(a, b):
    calls[0] += 1
    if calls[0] == limit:
        os._exit(137)
    real(a, b)

os.replace = replace
out = Path(sys.argv[1])
targets = [out, out.with_suffix(".md"), out.with_suffix(".json")]
with staged_files(targets, force=True) as staged:
    for t in targets:
        staged[t].write_text("new " + t.suffix)
"""


def _write_set(out: Path, tag: str, force: bool = False) -> None:
    with staged_files(summary_set(out), force=force) as staged:
        for t, s in staged.items():
            s.write_text(f"{tag} {t.suffix}")


def _contents(out: Path) -> dict[str, str | None]:
    return {t.suffix: (t.read_text() if t.exists() else None) for t in summary_set(out)}


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if any(k in p.name for k in (".staged", ".commit", ".lock")))


def test_a_set_lands_whole_and_leaves_nothing_beside_it(tmp_path):
    out = tmp_path / "run.h5"
    _write_set(out, "old")
    assert _contents(out) == {".h5": "old .h5", ".md": "old .md", ".json": "old .json"}
    assert _leftovers(tmp_path) == []
    _write_set(out, "new", force=True)
    assert _contents(out) == {".h5": "new .h5", ".md": "new .md", ".json": "new .json"}
    assert _leftovers(tmp_path) == []


def test_any_member_already_there_is_refused_without_force(tmp_path):
    out = tmp_path / "run.h5"
    out.with_suffix(".json").write_text("the user's")
    with pytest.raises(InputError, match=r"run\.json: already exists; pass --force"):
        _write_set(out, "new")
    assert _contents(out) == {".h5": None, ".md": None, ".json": "the user's"}


def test_an_error_while_staging_leaves_the_old_set_untouched(tmp_path):
    out = tmp_path / "run.h5"
    _write_set(out, "old")
    with pytest.raises(RuntimeError, match="the drive failed"), staged_files(summary_set(out), force=True) as staged:
        staged[out].write_text("new .h5")
        raise RuntimeError("the drive failed")
    assert _contents(out) == {".h5": "old .h5", ".md": "old .md", ".json": "old .json"}
    assert _leftovers(tmp_path) == []


def test_a_member_not_written_this_time_does_not_outlive_its_set(tmp_path):
    out, video = tmp_path / "run.h5", tmp_path / "run.mp4"
    with staged_files([out, video], force=False) as staged:
        staged[out].write_text("old")
        staged[video].write_text("old video")
    with staged_files([out, video], force=True) as staged:
        staged[out].write_text("new")  # this run drew no frame: no video
    assert out.read_text() == "new" and not video.exists()


def test_one_path_twice_is_a_programming_error(tmp_path):
    with pytest.raises(ValueError, match="names one path twice"), staged_files([tmp_path / "a", tmp_path / "a"],
                                                                               force=True):  # fmt: skip
        pass


@pytest.mark.parametrize("limit", [1, 2, 3, 4])
def test_a_kill_at_any_rename_leaves_the_old_set_or_the_new_one(tmp_path, limit):
    out = tmp_path / "run.h5"
    _write_set(out, "old")
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    p = subprocess.run([sys.executable, "-c", WRITER, str(out), str(limit)], env=env, capture_output=True, text=True)
    assert p.returncode == 137, p.stderr  # 4 renames: the record (the commit point), then 3 members
    old = {".h5": "old .h5", ".md": "old .md", ".json": "old .json"}
    new = {".h5": "new .h5", ".md": "new .md", ".json": "new .json"}
    if limit == 1:  # killed at the commit point: the old set, as if the run never happened
        assert _contents(out) == old and not commit_path(out).exists()
    else:  # killed after it: the record says what is left to do
        assert commit_path(out).exists()
    recover_files(out)  # what the next reader or writer of run.h5 does first
    assert _contents(out) == (old if limit == 1 else new)
    assert not commit_path(out).exists()
    _write_set(out, "newer", force=True)  # the next run drops what the kill left
    assert _leftovers(tmp_path) == []


def test_a_reader_finishes_a_set_killed_after_its_commit(tmp_path, tiny_frames):
    """open_artifact runs the recovery: a set killed between its renames reads as the new set."""
    import shutil

    from stages.io.artifacts import open_artifact

    out = tmp_path / "frames.h5"
    shutil.copy(tiny_frames, out)  # the new artifact, already moved into place ...
    (tmp_path / "frames.md").write_text("old .md")  # ... its summary not yet: the old one is there
    (tmp_path / "frames.staged.md").write_text("new .md")
    commit_path(out).write_text(
        '{"files": [{"staged": "frames.staged.md", "target": "frames.md", "present": true}]}', encoding="utf-8"
    )
    with open_artifact(out, "occplan.frames") as f:
        assert f.attrs["schema"] == "occplan.frames"
    assert (tmp_path / "frames.md").read_text() == "new .md" and not commit_path(out).exists()


def test_a_damaged_commit_record_is_one_line_naming_it(tmp_path):
    out = tmp_path / "run.h5"
    _write_set(out, "old")
    commit_path(out).write_text("{not json")
    with pytest.raises(InputError, match=r"run\.h5\.commit: is not a readable commit record"):
        recover_files(out)
