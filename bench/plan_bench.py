"""Planning benchmark: skeletonize and Hybrid A* on GT maps of the synthetic test split.

Usage: python bench/plan_bench.py [--frames F.h5 ...] [--baseline-maps 10] [--skeleton-baseline REV]

Default frames: data/frames_seq00.h5, _seq02 and _seq03 (rendered from the synthetic
town when missing). Prints, for the test-split GT maps (256 x 256, 0.4 m/px): skeletonize
ms per map; plan ms per map (median, p95), success rate, expansions/s and mean path cost for
the default and paper profiles; then the same default-profile search run uncompiled (numba
disabled, i.e. plain Python) on the first maps, in a subprocess of this run, and the ratio.

With ``--skeleton-baseline REV`` (a git revision) the skeleton stage of that revision
(``stages/planning/skeleton.py`` as it was: mask, closing, skeleton, graph) is loaded beside
today's and both are timed on the same maps, interleaved, in this process: the medians, their
ratio, and whether the two give the same waypoint graphs of the same mask. Today's stage also
finds the road arms (:mod:`stages.planning.arms`) and keeps GT's obstacles in GT's mask, which
that of 2ce2748 did not.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stages.core.geometry import BevGeometry
from stages.planning.frame import plan_problem, skeletonize_frame
from stages.planning.hybrid_astar import hybrid_astar, profile_config


def _ensure_frames(seq: int) -> Path:
    path = Path(f"data/frames_seq{seq:02d}.h5")
    if not path.exists():
        print(f"rendering {path} (synthetic town) ...", flush=True)
        subprocess.run([sys.executable, "-m", "occplan_cli", "render", "--seq", str(seq), "--workers", "2"], check=True)
    return path


def _load_cases(files: list[Path]) -> tuple[list[dict], BevGeometry]:
    from stages.io.artifacts import geometry_of
    from stages.io.frames import open_frames

    cases = []
    geom = None
    for path in files:
        with open_frames(path) as f:
            geom = geometry_of(f)
            for i in np.nonzero(f["split"][...] == 2)[0]:
                cases.append({"gt": f["gt"][int(i)], "goal_px": f["goal_px"][int(i)]})
    assert geom is not None
    return cases, geom


def _run_plans(items: list[tuple[np.ndarray, tuple, tuple]], geom: BevGeometry, profile: str) -> list[dict]:
    out = []
    for drivable, start, goal in items:
        r = hybrid_astar(drivable, start, goal, m_per_px=geom.m_per_px, cfg=profile_config(profile, geom.m_per_px))
        out.append({"ms": r.ms, "ok": r.success, "exp": r.expansions, "cost": r.cost})
    return out


def _old_skeleton(rev: str):  # noqa: ANN202
    """The module ``stages/planning/skeleton.py`` of git revision ``rev``, loaded under another name."""
    text = subprocess.run(["git", "show", f"{rev}:stages/planning/skeleton.py"], capture_output=True, text=True,
                          check=True).stdout  # fmt: skip
    tmp = Path(tempfile.mkdtemp()) / f"skeleton_{rev}.py"
    tmp.write_text(text)
    spec = importlib.util.spec_from_file_location(tmp.stem, tmp)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[tmp.stem] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _compare_skeletons(cases: list[dict], geom: BevGeometry, rev: str) -> None:
    old = _old_skeleton(rev)
    t_old, t_new, same = [], [], True
    for c in cases * 2:  # twice, interleaved: the first pass warms both
        t = time.perf_counter()
        d = old.drivable_mask(c["gt"], m_per_px=geom.m_per_px, kind="map", ego_px=geom.ego_px)
        g_old = old.skeleton_graph(d, m_per_px=geom.m_per_px)
        t_old.append(1000 * (time.perf_counter() - t))
        t = time.perf_counter()
        fs = skeletonize_frame(c["gt"], "gt", geom)
        t_new.append(1000 * (time.perf_counter() - t))
        # The graphs of the same mask must agree (GT's mask itself now keeps its obstacles).
        g, g_ref = fs.graph, old.skeleton_graph(fs.drivable, m_per_px=geom.m_per_px)
        same &= bool(np.array_equal(g_ref.waypoints, g.waypoints) and np.array_equal(g_ref.edges, g.edges)
                     and g_ref.branch_count == g.branch_count)  # fmt: skip
        del g_old
    n = len(cases)
    mo, mn = np.median(t_old[n:]), np.median(t_new[n:])
    print(
        f"skeleton stage, {rev} vs today (arms included), same {n} maps interleaved: median {mo:.2f} vs {mn:.2f} ms "
        f"per map, today / {rev} = {mn / mo:.3f}; same waypoint graphs: {same}"
    )


def _report(name: str, res: list[dict]) -> None:
    ms = np.array([r["ms"] for r in res])
    ok = np.array([r["ok"] for r in res])
    exp = np.array([r["exp"] for r in res])
    cost = np.array([r["cost"] for r in res])
    print(
        f"  {name:22s} median {np.median(ms):6.2f} ms  p95 {np.percentile(ms, 95):6.2f} ms  "
        f"success {100 * ok.mean():5.1f} %  {exp.sum() / (ms.sum() / 1000):9.0f} expansions/s  "
        f"mean cost {cost[ok].mean() if ok.any() else float('nan'):6.1f} m"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=Path, nargs="*")
    ap.add_argument("--baseline-maps", type=int, default=10)
    ap.add_argument("--skeleton-baseline", help="git revision whose skeleton stage to time beside today's")
    ap.add_argument("--_baseline", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._baseline is not None:  # the uncompiled child
        data = np.load(args._baseline, allow_pickle=False)
        geom = BevGeometry(int(data["size_px"]), float(data["m_per_px"]))
        items = [(d, tuple(s), tuple(g)) for d, s, g in zip(data["drivable"], data["start"], data["goal"], strict=True)]
        print(json.dumps(_run_plans(items, geom, "default")))
        return
    files = args.frames or [_ensure_frames(0), _ensure_frames(2), _ensure_frames(3)]
    cases, geom = _load_cases(files)
    names = ", ".join(map(str, files))
    print(f"{len(cases)} GT maps of the test split from {names} ({geom.size_px} px, {geom.m_per_px} m/px)")
    if len(cases) < 200:
        print(f"  note: fewer than 200 maps ({len(cases)})")
    t_skel, items = [], []
    for c in cases:
        t = time.perf_counter()
        fs = skeletonize_frame(c["gt"], "gt", geom)
        t_skel.append(1000 * (time.perf_counter() - t))
        prob = plan_problem(fs.drivable, fs.graph, c["goal_px"], geom, profile_config("default", geom.m_per_px))
        if prob.goal is not None:
            items.append((fs.drivable, prob.start, (float(prob.goal[0]), float(prob.goal[1]))))
    print(
        f"skeletonize (mask, closing, skeleton, graph): median {np.median(t_skel):.2f} ms, "
        f"p95 {np.percentile(t_skel, 95):.2f} ms per map"
    )
    if args.skeleton_baseline:
        _compare_skeletons(cases, geom, args.skeleton_baseline)
    print(f"plans ({len(items)} maps with a local goal):")
    _run_plans(items[:2], geom, "default")  # load the compiled code
    default = _run_plans(items, geom, "default")
    _report("default (numba)", default)
    _report("paper (numba)", _run_plans(items, geom, "paper"))
    k = min(args.baseline_maps, len(items))
    with tempfile.TemporaryDirectory() as tmp:
        blob = Path(tmp) / "maps.npz"
        np.savez(
            blob, drivable=np.stack([d for d, _, _ in items[:k]]), start=np.array([s for _, s, _ in items[:k]]),
            goal=np.array([g for _, _, g in items[:k]]), size_px=geom.size_px, m_per_px=geom.m_per_px,
        )  # fmt: skip
        env = dict(os.environ, NUMBA_DISABLE_JIT="1")
        t = time.perf_counter()
        out = subprocess.run(
            [sys.executable, __file__, "--_baseline", str(blob)], env=env, capture_output=True, text=True, check=True
        )
        wall = time.perf_counter() - t
    plain = json.loads(out.stdout.strip().splitlines()[-1])
    _report(f"default, plain Python ({k})", plain)
    same = [r["ms"] for r in default[:k]]
    print(
        f"speed-up of the compiled search on the same {k} maps: "
        f"{np.median([p['ms'] for p in plain]) / np.median(same):.0f}x (medians); child wall {wall:.0f} s"
    )
    agree = all(
        a["ok"] == b["ok"] and abs(a["cost"] - b["cost"]) < 1e-6 for a, b in zip(plain, default[:k], strict=True)
    )
    print(f"plain Python and compiled plans agree: {agree}")


if __name__ == "__main__":
    main()
