"""Tables 1 and 2 as Markdown, CSV, JSON and LaTeX, read off the metric registry.

A cell shows ``value ± half-width`` of its 95 % interval (the JSON holds the bounds); the
best row of a column (GT excluded, ``best`` of the metric) is bold; on a safety column
(:attr:`~stages.metrics.registry.Metric.safety`) only rows that fail no more often than OL can
be (a planner that refuses to plan must not win safety). Table 2 shows ``hard / easy`` in each
cell.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from stages.core.stats import Estimate
from stages.metrics.formatting import value_interval, value_pm
from stages.metrics.registry import BY_KEY, Metric

#: Rows that are references, never bold.
REFERENCE_ROWS = ("GT",)


def fmt_cell(cell: Estimate | None, digits: int) -> str:
    """``12.34 ± 0.56``, ``12.34`` without an interval, ``N/A`` without a value."""
    return "N/A" if cell is None else value_pm(cell.value, cell.low, cell.high, digits)


#: The row whose failed share bounds who may be bold on a safety column.
FAILURE_BOUND_ROW = "OL"


def may_be_bold(rows: dict[str, dict[str, Estimate]], name: str, m: Metric) -> bool:
    """Whether row ``name`` may be bold on ``m``: not a reference row, and on a safety column
    failing no more often than :data:`FAILURE_BOUND_ROW` (when the table has it)."""
    if name in REFERENCE_ROWS:
        return False
    ol, me = rows.get(FAILURE_BOUND_ROW, {}).get("failed_pct"), rows[name].get("failed_pct")
    if not m.safety or ol is None or me is None or not math.isfinite(ol.value):
        return True
    return bool(math.isfinite(me.value) and me.value <= ol.value + 1e-9)


def _best_value(rows: dict[str, dict[str, Estimate]], m: Metric) -> float | None:
    vals = [r[m.key].value for name, r in rows.items() if may_be_bold(rows, name, m) and m.key in r]
    vals = [v for v in vals if math.isfinite(v)]
    if m.best is None or not vals:
        return None
    return min(vals) if m.best == "min" else max(vals)


def table_text(
    columns: list[dict[str, dict[str, Estimate]]], metrics: list[Metric], sep: str = " / "
) -> tuple[list[str], list[list[tuple[str, bool]]]]:
    """Header and cells ``(text, bold)`` of a table. ``columns`` holds one ``{row: {key: Estimate}}``
    per part of a cell (Table 1: one; Table 2: hard, easy); a cell is bold when every part is
    the best of its column."""
    header = ["Model"] + [m.title + (" (hard / easy)" if len(columns) > 1 else "") for m in metrics]
    best = [{m.key: _best_value(col, m) for m in metrics} for col in columns]
    out = []
    for name in columns[0]:
        line = [(name, False)]
        for m in metrics:
            parts = [col[name].get(m.key) for col in columns]
            text = sep.join(fmt_cell(c, m.digits) for c in parts)
            bold = all(
                may_be_bold(col, name, m) and c is not None and b[m.key] is not None and c.value == b[m.key]
                for c, b, col in zip(parts, best, columns, strict=True)
            )
            line.append((text, bold))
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


def _tex(s: str) -> str:
    return s.replace("%", r"\%").replace("#", r"\#").replace("_", r"\_").replace("±", r"$\pm$")


def to_latex(header: list[str], cells: list[list[tuple[str, bool]]], caption: str, label: str) -> str:
    lines = [
        r"\begin{table}[t]", r"\centering", rf"\caption{{{_tex(caption)}}}", rf"\label{{{label}}}",
        r"\begin{tabular}{l" + "c" * (len(header) - 1) + "}", r"\toprule",
        " & ".join(_tex(h) for h in header) + r" \\", r"\midrule",
    ]  # fmt: skip
    for row in cells:
        lines.append(" & ".join(rf"\textbf{{{_tex(t)}}}" if b else _tex(t) for t, b in row) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}", r"\end{table}"]
    return "\n".join(lines) + "\n"


def finite_or_none(obj: object) -> object:
    """JSON-safe copy: NaN and infinities become None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    return obj


def write_table(
    out_dir: Path, stem: str, columns: dict[str, dict[str, dict[str, Estimate]]], metrics: list[Metric], caption: str,
    extra: dict | None = None,
) -> str:  # fmt: skip
    """Write ``stem.md``, ``.csv``, ``.json`` and ``.tex`` of a table; returns the Markdown.

    ``columns`` maps a part name ("all", or "hard" and "easy") to ``{row: {key: Estimate}}``; the
    JSON holds ``rows -> metric -> part -> {value, low, high, n}`` and ``extra``.
    """
    header, cells = table_text(list(columns.values()), metrics)
    md = to_markdown(header, cells)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{stem}.md").write_text(f"{caption}\n\n{md}")
    (out_dir / f"{stem}.csv").write_text(to_csv(header, cells))
    first = next(iter(columns.values()))
    rows = {
        name: {m.key: {part: col[name][m.key].as_json() for part, col in columns.items()} for m in metrics}
        for name in first
    }
    doc = {"caption": caption, "metrics": {m.key: m.title for m in metrics}, "rows": rows, **(extra or {})}
    (out_dir / f"{stem}.json").write_text(json.dumps(finite_or_none(doc), indent=1))
    (out_dir / f"{stem}.tex").write_text(to_latex(header, cells, caption, f"tab:{stem.replace('.', '-')}"))
    return md


def differences_markdown(diffs: dict[str, dict[str, Estimate]], reference: str, keys: list[str]) -> str:
    """Row - reference per metric with its paired 95 % interval; an asterisk marks a difference
    whose interval excludes 0."""
    header = ["Row - " + reference] + [BY_KEY[k].title for k in keys]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, row in diffs.items():
        cells = []
        for k in keys:
            d = row[k]
            star = " *" if d.outside_interval and math.isfinite(d.value) else ""
            cells.append(value_interval(d.value, d.low, d.high, BY_KEY[k].digits) + star)
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


#: The headline's one Table 2 column: compliant plans of the hard (turn) frames, where a plan
#: has to drive into predicted space.
HARD_COLUMN = ("compliant_pct", "hard", "Compliant hard %")


def headline_markdown(table1: dict, table2: dict | None = None) -> str:
    """The README's headline table from a Table 1 JSON (``results/table1.json``): the model and
    each :func:`~stages.metrics.registry.headline` metric, ``value ± half the 95 % interval``;
    with ``table2`` (``results/table2.json``) also :data:`HARD_COLUMN`.

    At most seven columns, so it reads at 100 characters a line; every other figure is in the
    full tables (``results/README.md``)."""
    from stages.metrics.registry import headline

    metrics = headline()
    header = ["Model", *(f"{m.short}" for m in metrics), *([HARD_COLUMN[2]] if table2 is not None else [])]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, cells in table1["rows"].items():
        picked = [cells.get(m.key, {}).get("all") for m in metrics]
        if table2 is not None:
            picked.append(table2["rows"].get(name, {}).get(HARD_COLUMN[0], {}).get(HARD_COLUMN[1]))
        lines.append("| " + " | ".join([name, *map(_headline_cell, picked)]) + " |")
    return "\n".join(lines) + "\n"


def _headline_cell(cell: dict | None) -> str:
    if cell is None or cell.get("value") is None:
        return "N/A"
    v, lo, hi = cell["value"], cell.get("low"), cell.get("high")
    half = (hi - lo) / 2 if lo is not None and hi is not None else None
    return f"{v:.1f}" if half is None else f"{v:.1f} ±{half:.1f}"  # one space less: 7 columns in 100 characters
