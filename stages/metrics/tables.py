"""Tables 1 and 2 as Markdown, CSV, JSON and LaTeX (booktabs, best per column in bold)."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from stages.metrics.score import COLUMNS


def _fmt(v: float | None, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "N/A"
    return f"{v:.{digits}f}"


def _best(rows: dict[str, dict[str, float]], col: str, skip: tuple[str, ...]) -> float | None:
    vals = [
        r[col] for name, r in rows.items() if name not in skip and r.get(col) is not None and not math.isnan(r[col])
    ]
    if not vals:
        return None
    rule = COLUMNS[col][1]
    if rule == "near100":
        return min(vals, key=lambda v: abs(v - 100.0))
    return min(vals) if rule == "min" else max(vals)


def table_cells(
    rows: dict[str, dict[str, float]], cols: list[str], split: bool
) -> tuple[list[str], list[list[tuple[str, bool]]]]:
    """Header and cells ``(text, is_best)``; with ``split`` each column shows ``hard / easy``.

    GT is the reference row: it is shown but never marked best.
    """
    header = ["Model"] + [COLUMNS[c][0] + (" (hard / easy)" if split else "") for c in cols]
    out = []
    for name, r in rows.items():
        line = [(name, False)]
        for c in cols:
            if split:
                bh = _best({k: {c: v[c + "_hard"]} for k, v in rows.items()}, c, ("GT",))
                be = _best({k: {c: v[c + "_easy"]} for k, v in rows.items()}, c, ("GT",))
                h, e = r[c + "_hard"], r[c + "_easy"]
                best = name != "GT" and h == bh and e == be
                line.append((f"{_fmt(h)} / {_fmt(e)}", best))
            else:
                best = name != "GT" and r.get(c) is not None and r[c] == _best(rows, c, ("GT",))
                line.append((_fmt(r.get(c), 0 if c == "fps" else 2), best))
        out.append(line)
    return header, out


def to_markdown(header: list[str], cells: list[list[tuple[str, bool]]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in cells:
        lines.append("| " + " | ".join(f"**{t}**" if b else t for t, b in row) + " |")
    return "\n".join(lines) + "\n"


def to_csv(header: list[str], cells: list[list[tuple[str, bool]]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    for row in cells:
        w.writerow([t for t, _ in row])
    return buf.getvalue()


def to_latex(header: list[str], cells: list[list[tuple[str, bool]]], caption: str, label: str) -> str:
    esc = lambda s: s.replace("%", r"\%").replace("#", r"\#").replace("_", r"\_")  # noqa: E731
    lines = [
        r"\begin{table}[t]", r"\centering", rf"\caption{{{esc(caption)}}}", rf"\label{{{label}}}",
        r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}", r"\toprule",
        " & ".join(esc(h) for h in header) + r" \\", r"\midrule",
    ]  # fmt: skip
    for row in cells:
        lines.append(" & ".join(rf"\textbf{{{esc(t)}}}" if b else esc(t) for t, b in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def finite_or_none(obj: object) -> object:
    """JSON-safe copy: NaN and infinities become None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    return obj


def write_table(
    out_dir: Path, stem: str, rows: dict[str, dict[str, float]], cols: list[str], split: bool, caption: str
) -> str:
    """Write ``stem.md``, ``.csv``, ``.json`` and ``.tex``; returns the Markdown."""
    header, cells = table_cells(rows, cols, split)
    md = to_markdown(header, cells)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{stem}.md").write_text(f"{caption}\n\n{md}")
    (out_dir / f"{stem}.csv").write_text(to_csv(header, cells))
    (out_dir / f"{stem}.json").write_text(json.dumps({"caption": caption, "rows": finite_or_none(rows)}, indent=1))
    (out_dir / f"{stem}.tex").write_text(to_latex(header, cells, caption, f"tab:{stem}"))
    return md
