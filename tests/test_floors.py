"""The floors run one way (docs/architecture.md): the checker passes on this tree and fails on a
scratch copy with one upward import added, at module level or inside a function."""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHECKER = ROOT / "tools" / "check_floors.py"


def _checker():  # noqa: ANN202
    spec = importlib.util.spec_from_file_location("check_floors", CHECKER)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["check_floors"] = mod  # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


def _scratch(tmp_path: Path) -> Path:
    copy = tmp_path / "tree"
    for top in ("stages", "occplan_cli"):
        shutil.copytree(ROOT / top, copy / top, ignore=shutil.ignore_patterns("__pycache__"))
    return copy


def test_every_import_of_this_tree_runs_downwards() -> None:
    assert _checker().violations(ROOT) == []


@pytest.mark.parametrize(
    ("target", "line", "where"),
    [
        # io may not read what the closed loop computes (the score of a file while writing it)
        ("stages/io/sim.py", "from stages.sim.metrics import driving_score\n", "module"),
        # an algorithm may not use another algorithm, even inside a function
        ("stages/planning/frame.py", "    from stages.render.split import assign_splits\n", "function"),
        # the core stands on nothing
        ("stages/core/geometry.py", "import stages.pipelines.plan\n", "module"),
        # the tables may not import the log replay (the evaluation floor is ordered)
        ("stages/metrics/score.py", "from stages.drive.metrics import Estimate\n", "module"),
    ],
)
def test_an_upward_import_fails_the_check(tmp_path: Path, target: str, line: str, where: str) -> None:
    copy = _scratch(tmp_path)
    path = copy / target
    text = path.read_text()
    if where == "module":
        text = text.replace("from __future__ import annotations\n", "from __future__ import annotations\n" + line, 1)
    else:
        text += "\n\ndef _scratch_upward() -> None:\n" + line + "    return None\n"
    path.write_text(text)
    bad = _checker().violations(copy)
    assert len(bad) >= 1 and all(target in b for b in bad), bad
    # and the command make lint runs exits non-zero, naming the file
    run = subprocess.run([sys.executable, str(CHECKER), str(copy)], capture_output=True, text=True)
    assert run.returncode == 1 and target in run.stdout


def test_type_checking_imports_are_exempt_and_new_top_level_modules_must_say_their_floor(tmp_path: Path) -> None:
    copy = _scratch(tmp_path)
    path = copy / "stages/io/sim.py"
    path.write_text(path.read_text().replace(
        "from __future__ import annotations\n",
        "from __future__ import annotations\nfrom typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from stages.sim.loop import EpisodeResult\n", 1))  # fmt: skip
    assert _checker().violations(copy) == []
    (copy / "stages/newthing.py").write_text('"""x"""\n')
    bad = _checker().violations(copy)
    assert len(bad) == 1 and "stands on no floor" in bad[0]


def test_the_package_graph_has_no_cycle() -> None:
    chk = _checker()
    edges: dict[str, set[str]] = {}
    for top in ("stages", "occplan_cli"):
        for path in (ROOT / top).rglob("*.py"):
            module = chk.module_name(ROOT, path)
            src = chk.place_of(module)
            for _, target in chk.imports_of(path, module):
                dst = chk.place_of(target)
                if dst is not None and dst.name not in (src.name, "stages"):
                    edges.setdefault(src.name, set()).add(dst.name)
    seen: dict[str, int] = {}

    def visit(n: str, stack: list[str]) -> None:
        seen[n] = 1
        for m in edges.get(n, ()):
            assert seen.get(m) != 1, f"cycle: {' -> '.join([*stack, n, m])}"
            if m not in seen:
                visit(m, [*stack, n])
        seen[n] = 2

    for n in list(edges):
        if n not in seen:
            visit(n, [])
    assert len(edges) >= 10  # the graph was read (most units import something)
