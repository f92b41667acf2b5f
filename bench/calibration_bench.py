"""How calibrated is each model's road probability? Per pixel, by distance to the scan, and per box.

Usage: python bench/calibration_bench.py --models DIR [--frames F.h5 ...] [--n 100] [--boxes 40]
       [--figure docs/figures/calibration.png]

For every ``*.h5`` model in ``--models`` (an ``occplan.model`` each; ``make reproduce-table1``
leaves them in ``data/models``) and the nearest fill, predicts ``--n`` evenly spread val frames
of each frames file at the frames' size (as ``occplan inpaint`` does) and prints
(:mod:`stages.metrics.calibration`):

* per pixel, over the pixels the scan did not see and GT knows: the expected calibration error
  (ECE) and Brier score, overall and in bands of distance to the nearest seen pixel, with the
  band's road share;
* temperature scaling fitted on the first half of the val frames, ECE and Brier on the second
  half before and after (the fit never sees the pixels it is judged on);
* per box, ``--boxes`` car boxes a frame on pixels the model calls road: how often the box is
  really more than 0.3 m off GT's road, against the mean risk each pooling rule gives it and that
  rule's ECE.

The figure shows each row's reliability diagrams (per pixel; per box under independence). Val
split only: calibration is fitted and chosen on val.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from stages.fill import nearest_fill
from stages.metrics.calibration import (
    DISTANCE_BANDS_M,
    POOLINGS,
    BoxOutcomes,
    PixelOutcomes,
    apply_temperature,
    box_outcomes,
    brier,
    fit_temperature,
    pixel_outcomes,
    reliability,
)
from stages.models.diagnosis import val_frames


def _predictions(model_file: Path | None, scans: np.ndarray, m_per_px: float) -> np.ndarray:
    if model_file is None:
        return np.stack([nearest_fill(s, m_per_px)[1] for s in scans]).astype(np.float32)
    from stages.models.inference import inpaint_all
    from stages.models.pipeline import load_trained, resolve_device

    dev = resolve_device("cpu")
    model, tcfg, _, _ = load_trained(model_file, dev)
    return inpaint_all(model, lambda a, b: scans[a:b], len(scans), tcfg.work_px, dev)[1].astype(np.float32)


def _band_label(lo: float, hi: float) -> str:
    return f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f">= {lo:g} m"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, required=True, help="folder of occplan.model files")
    ap.add_argument("--frames", type=Path, nargs="+", default=[Path("data/frames_seq00.h5")])
    ap.add_argument("--n", type=int, default=100, help="val frames per frames file")
    ap.add_argument("--boxes", type=int, default=40, help="boxes sampled per frame")
    ap.add_argument("--figure", type=Path, default=None)
    args = ap.parse_args()
    scans, gts, geom = val_frames(args.frames, args.n)
    half = len(scans) // 2
    rows: list[tuple[str, Path | None]] = [("Nearest fill", None)]
    rows += [(p.stem, p) for p in sorted(args.models.glob("*.h5"))]
    print(f"{len(scans)} val frames of {', '.join(str(p) for p in args.frames)} ({geom.size_px} px, "
          f"{geom.m_per_px} m/px); {args.boxes} boxes a frame")  # fmt: skip
    results = {}
    for name, path in rows:
        t0 = time.perf_counter()
        prob = _predictions(path, scans, geom.m_per_px)
        rng = np.random.default_rng(0)
        triples = list(zip(prob, scans, gts, strict=True))
        pix = [pixel_outcomes(p, s, g, geom.m_per_px) for p, s, g in triples]
        boxes = [box_outcomes(p, s, g, geom.m_per_px, args.boxes, rng) for p, s, g in triples]
        results[name] = (PixelOutcomes.concatenate(pix), PixelOutcomes.concatenate(pix[:half]),
                         PixelOutcomes.concatenate(pix[half:]), BoxOutcomes.concatenate(boxes),
                         time.perf_counter() - t0)  # fmt: skip

    print("\n### Per pixel (unseen, GT-known): ECE / Brier, and road share, by distance to the scan\n")
    bands = list(zip(DISTANCE_BANDS_M[:-1], DISTANCE_BANDS_M[1:], strict=True))
    print("| row | all | " + " | ".join(_band_label(lo, hi) for lo, hi in bands) + " |")
    print("|---|---|" + "---|" * len(bands))
    for name, (pix, *_rest) in results.items():
        cells = []
        for part in [pix] + [pix.band(lo, hi) for lo, hi in bands]:
            rel = reliability(part.prob, part.is_road)
            cells.append(f"{rel.ece:.3f} / {brier(part.prob, part.is_road):.3f} ({100 * rel.base_rate:.0f} % road)"
                         if rel.total else "n/a")  # fmt: skip
        print(f"| {name} | " + " | ".join(cells) + " |")

    print("\n### Temperature scaling (fit on the first half of val, judged on the second)\n")
    print("| row | T | ECE before | ECE after | Brier before | Brier after | pixels judged |")
    print("|---|---|---|---|---|---|---|")
    for name, (_pix, fit, judge, _box, _s) in results.items():
        t = fit_temperature(fit.prob, fit.is_road)
        after = apply_temperature(judge.prob, t)
        print(f"| {name} | {t:.2f} | {reliability(judge.prob, judge.is_road).ece:.3f} | "
              f"{reliability(after, judge.is_road).ece:.3f} | {brier(judge.prob, judge.is_road):.3f} | "
              f"{brier(after, judge.is_road):.3f} | {len(judge.prob):,} |")  # fmt: skip

    print("\n### Per box (the car's box on pixels the model calls road): off-road share against pooled risk\n")
    print("| row | boxes | off road (%) | " + " | ".join(f"mean risk, {r} (ECE)" for r in POOLINGS) + " | s |")
    print("|---|---|---|" + "---|" * len(POOLINGS) + "---|")
    for name, (_p, _f, _j, box, secs) in results.items():
        cells = [f"{100 * box.risk[r].mean():.1f} % ({reliability(box.risk[r], box.off_road).ece:.3f})"
                 for r in POOLINGS]  # fmt: skip
        print(f"| {name} | {len(box.off_road):,} | {100 * box.off_road.mean():.1f} | " + " | ".join(cells)
              + f" | {secs:.0f} |")  # fmt: skip

    if args.figure is not None:
        _figure(results, args.figure)
        print(f"\nwrote {args.figure}")


def _figure(results: dict, out: Path) -> None:
    from stages.viz import grid, line_plot, write_png

    panels = []
    for title, pick in [("per pixel (unseen, GT-known): % road", lambda pix, box: (pix.prob, pix.is_road)),
                        ("per car box, independent: % off road",
                         lambda pix, box: (box.risk["independent"], box.off_road))]:  # fmt: skip
        series = {"ideal": (np.array([0.0, 100.0]), np.array([0.0, 100.0]))}
        for name, (pix, _f, _j, box, _s) in results.items():
            rel = reliability(*pick(pix, box))
            full = rel.count > 0
            # Short names: the legend has 70 px; the ECEs are in the printed tables.
            series[name.split()[0].lower()[:10]] = (100 * rel.mean_prob[full], 100 * rel.frequency[full])
        panels.append(line_plot(series, title, "predicted %", "observed %", size=(520, 340)))
    out.parent.mkdir(parents=True, exist_ok=True)
    write_png(str(out), grid(panels, 2))


if __name__ == "__main__":
    main()
