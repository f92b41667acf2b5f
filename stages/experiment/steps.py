"""The step memo: run a step unless what it wrote is what the same call on the same inputs wrote.

Each step's record in ``<data>/reproduce-steps.json`` holds a key (the function, its arguments
and the content hashes of its inputs), the identity of what the call resolves to beyond its
arguments (a training's model and schedule configs), the hash of what it wrote and the seconds
it took: like make's timestamps, but by content.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from stages.io import artifacts as A
from stages.io.parts import run_key


@dataclass(frozen=True)
class StepTime:
    """What one step took when it ran (``reused``: it was up to date in this invocation)."""

    name: str
    seconds: float
    reused: bool


@dataclass(frozen=True)
class StepCall:
    """One step for :meth:`Steps.run_concurrently`: ``fn(**kwargs)`` writes ``target`` from ``inputs``."""

    name: str
    target: Path
    fn: Callable[..., object]
    inputs: list[Path]
    kwargs: dict[str, Any] = field(default_factory=dict)


def _quiet(_: str) -> None:
    pass


def _timed_call(call: StepCall) -> tuple[str, float]:
    t = time.perf_counter()
    call.fn(**call.kwargs)
    return call.name, time.perf_counter() - t


@dataclass
class Steps:
    """Runs a step unless its record says it is up to date; times every step.

    Parameters
    ----------
    memo_path : Path
        The JSON memo.
    force : bool
        Run every step, up to date or not.
    log : callable
        Receives one line per step: ``"up to date NAME"``, ``"run NAME"``, ``"  NAME: 1.2 s"``.
    """

    memo_path: Path
    force: bool
    log: Callable[[str], None] = _quiet
    timings: list[StepTime] = field(default_factory=list)
    memo: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            self.memo = json.loads(self.memo_path.read_text())
        except (OSError, ValueError):
            self.memo = {}

    @staticmethod
    def _hash(path: Path) -> str | None:
        if path.is_dir() or not path.exists():
            return None
        return A.sha256_file(path)

    def _key(self, fn: Callable[..., object], inputs: list[Path], kwargs: Mapping[str, Any]) -> str:
        return run_key({"fn": f"{fn.__module__}.{fn.__qualname__}", "kwargs": kwargs,
                        "inputs": [self._hash(Path(p)) for p in inputs]})  # fmt: skip

    def _fresh(self, target: Path, key: str, ident: str | None) -> bool:
        record = self.memo.get(str(target)) or {}
        return (not self.force and (record.get("key"), record.get("sha256")) == (key, self._hash(target))
                and record.get("identity", ident) == ident)  # fmt: skip

    def run(
        self, name: str, target: Path, fn: Callable[..., object], inputs: list[Path], *, identity: object = None,
        call_options: Mapping[str, Any] | None = None, **kwargs: Any,
    ) -> None:  # fmt: skip
        """``fn(**kwargs)`` writes ``target`` from ``inputs``; skipped when ``target`` is what the
        same call on the same inputs wrote before.

        ``identity`` is what the call resolves to beyond its arguments (a training's model and
        schedule configs, code defaults filled in): when it changes, the step reruns, though no
        argument did. A record written before identities were kept is trusted once and takes
        the current identity. ``call_options`` change how the step runs, not what it writes
        (e.g. continue an interrupted training): they are passed to ``fn`` but are not in the key.
        """
        key = self._key(fn, inputs, kwargs)
        ident = None if identity is None else run_key({"identity": identity})
        if self._fresh(target, key, ident):
            self._reuse(name, target, ident)
            return
        t = time.perf_counter()
        self.log(f"run {name}")
        fn(**kwargs, **dict(call_options or {}))
        seconds = time.perf_counter() - t
        record = {"key": key, "sha256": self._hash(target), "seconds": seconds}
        self._save(target, record if ident is None else {**record, "identity": ident})
        self.log(f"  {name}: {seconds:.1f} s")
        self.timings.append(StepTime(name, seconds, False))

    def _reuse(self, name: str, target: Path, ident: str | None) -> None:
        """Log an up-to-date step; it reports what it took when it ran (recorded in the memo)."""
        record = self.memo.get(str(target)) or {}
        self.log(f"up to date {name}")
        if record.get("identity") != ident:
            self._save(target, {**record, "identity": ident})
        self.timings.append(StepTime(name, float(record.get("seconds", 0.0)), True))

    def run_concurrently(self, calls: list[StepCall], workers: int) -> None:
        """Run the ``calls`` that are not up to date in ``workers`` processes at once, one thread
        each (:func:`~stages.pipelines.render.single_threaded_pool`), each process taking the next
        call when it is free (give the longest first).

        For steps whose work is partly serial (the synthetic town: ray casting in parallel,
        the voxel map and the files not): two at once on one thread each beat one after the
        other on both cores (docs/benchmarks.md). Each step's ``seconds`` is its share of the
        elapsed time (its own time scaled so that the shares add up to the elapsed time), so
        stage totals stay wall-clock; ``process_seconds`` is its own. With ``workers`` <= 1 or
        one step to run, the steps run here, one after the other. The first error of a step is
        raised once the steps running beside it are stopped.
        """
        todo = []
        for c in calls:
            key = self._key(c.fn, c.inputs, c.kwargs)
            if self._fresh(c.target, key, None):
                self._reuse(c.name, c.target, None)
            else:
                todo.append((c, key))
        if workers <= 1 or len(todo) <= 1:
            for c, _ in todo:
                self.run(c.name, c.target, c.fn, c.inputs, **c.kwargs)
            return
        keys = {c.name: (c, key) for c, key in todo}
        own: dict[str, float] = {}
        t0 = time.perf_counter()
        for c, _ in todo:
            self.log(f"run {c.name} (with {min(workers, len(todo)) - 1} beside it)")
        from stages.pipelines.render import single_threaded_pool

        with single_threaded_pool(min(workers, len(todo))) as pool:
            for name, seconds in pool.imap_unordered(_timed_call, [c for c, _ in todo]):
                own[name] = seconds
                c, key = keys[name]  # recorded at once: a later step's failure keeps this one done
                self._save(c.target, {"key": key, "sha256": self._hash(c.target), "seconds": seconds,
                                      "process_seconds": seconds})  # fmt: skip
                self.log(f"  {name}: {seconds:.1f} s")
        scale = (time.perf_counter() - t0) / max(sum(own.values()), 1e-9)
        for name, seconds in own.items():
            target = keys[name][0].target
            self._save(target, {**self.memo[str(target)], "seconds": seconds * scale})
            self.timings.append(StepTime(name, seconds * scale, False))

    def add_time(self, name: str, seconds: float) -> None:
        """Time a piece of work that is not a memoised step (scoring, reports)."""
        self.timings.append(StepTime(name, seconds, False))

    def _save(self, target: Path, record: dict[str, Any]) -> None:
        self.memo[str(target)] = record
        self.memo_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.memo_path.with_name(self.memo_path.name + ".partial")
        tmp.write_text(json.dumps(self.memo, indent=1, sort_keys=True))
        os.replace(tmp, self.memo_path)

    def table(self) -> str:
        """Seconds per stage (what each step took when it ran, whichever invocation ran it), Markdown."""
        stages: dict[str, float] = {}
        for t in self.timings:
            stage = t.name.split(" ")[0]
            stages[stage] = stages.get(stage, 0.0) + t.seconds
        lines = ["| stage | seconds |", "|---|---|"] + [f"| {k} | {v:.0f} |" for k, v in stages.items()]
        lines.append(f"| **total** | **{sum(stages.values()):.0f}** |")
        reused = sum(t.reused for t in self.timings)
        if reused:
            lines.append(f"\n{reused} of {len(self.timings)} steps were up to date in this invocation; their "
                         "times are those of the invocation that ran them.")  # fmt: skip
        return "\n".join(lines)


def training_identity(model: str, preset: str, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The resolved model and schedule configs of a training (code defaults included), for the
    step memo: a new default of a model's config must retrain, though no argument changed."""
    from stages.pipelines.models import resolve_training

    mcfg, tcfg = resolve_training(model, preset, overrides=overrides)
    return {"model": asdict(mcfg), "train": asdict(tcfg)}
