"""Check that occplan's floors run one way (docs/architecture.md).

Every import in ``stages/`` and ``occplan_cli/`` counts, at module level or inside a function,
as import-linter counts them; only imports under ``if TYPE_CHECKING:`` are exempt (they never
run). An import is allowed when it goes down a floor, or stays inside one unit of a floor
(a package of the algorithms, say). The algorithms do not import each other; the evaluation
units stand on each other in one order (tables, then the log replay, then the closed loop).

    python tools/check_floors.py [ROOT]     # exit 1 and one line per upward import

Also refused: a module that no floor names (a new top-level module must say where it stands).
"""

from __future__ import annotations

import ast
import sys
from dataclasses import dataclass
from pathlib import Path

#: Bottom to top. Each floor lists its units (a module or package prefix); ``ordered`` floors
#: let a unit import the units listed before it, the others keep their units independent.
FLOORS: tuple[tuple[str, tuple[str, ...], bool], ...] = (
    ("core", ("stages.core", "stages"), True),
    ("io", ("stages.io",), True),
    (
        "algorithms",
        (
            "stages.synth",
            "stages.render",
            "stages.models",
            "stages.planning",
            "stages.compliance",
            "stages.fill",
            "stages.postprocess",
            "stages.viz",
        ),
        False,
    ),  # fmt: skip
    ("evaluation", ("stages.metrics", "stages.drive", "stages.sim"), True),
    ("pipelines", ("stages.pipelines", "stages.experiment"), True),
    ("cli", ("occplan_cli",), True),
)


@dataclass(frozen=True)
class Place:
    floor: int
    unit: int
    name: str

    def __str__(self) -> str:
        return f"{FLOORS[self.floor][0]}:{self.name}"


def place_of(module: str) -> Place | None:
    """The floor and unit of a dotted module name (longest unit prefix wins); None outside occplan."""
    best: Place | None = None
    best_len = -1
    for f, (_, units, _) in enumerate(FLOORS):
        for u, prefix in enumerate(units):
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = Place(f, u, prefix), len(prefix)
    return best


def allowed(src: Place, dst: Place) -> bool:
    if dst.floor != src.floor:
        return dst.floor < src.floor
    if dst.unit == src.unit:
        return True
    return FLOORS[src.floor][2] and dst.unit < src.unit


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                skip.update(id(n) for n in ast.walk(child))
    return skip


def imports_of(path: Path, module: str) -> list[tuple[int, str]]:
    """(line, imported module) of every import in ``path`` but those under ``if TYPE_CHECKING:``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skip = _type_checking_nodes(tree)
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = module.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((node.lineno, target))
            # ``from stages import labels`` imports the module stages.core.labels
            out += [(node.lineno, f"{target}.{a.name}") for a in node.names]
    return out


def violations(root: Path) -> list[str]:
    """One line per upward or sideways import under ``root`` (and per module no floor names)."""
    root = Path(root)
    bad = []
    for top in ("stages", "occplan_cli"):
        for path in sorted((root / top).rglob("*.py")):
            module = module_name(root, path)
            src = place_of(module)
            if src is None or (src.name == "stages" and module != "stages"):
                bad.append(f"{path.relative_to(root)}: module {module} stands on no floor (docs/architecture.md)")
                continue
            for line, target in imports_of(path, module):
                dst = place_of(target)
                if dst is None or dst.name == src.name:
                    continue
                if dst.name == "stages" and target != "stages":
                    # ``from stages import X``: judged by the module X, when X is one
                    continue
                if not allowed(src, dst):
                    bad.append(f"{path.relative_to(root)}:{line}: {module} ({src}) imports {target} ({dst})")
    return bad


def main(argv: list[str]) -> int:
    root = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent.parent
    bad = violations(root)
    for line in bad:
        print(line)
    if bad:
        print(f"{len(bad)} import(s) against the floors (docs/architecture.md)")
        return 1
    print("floors: every import runs downwards")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
