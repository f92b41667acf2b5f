"""Byte-flip campaign worker: damage artifacts at random bytes and run every command that
reads them, in this process (Typer's runner), one JSON line per case on stdout.

``python -m tests.faults.byteflip MANIFEST CASES SEED`` where MANIFEST is a JSON file
``{"files": {kind: path}, "work": dir}``. Before each case the worker prints
``{"start": i, ...}`` so a parent that sees no line for a while knows which case hangs. Each
case XORs 1-4 bytes of one artifact (uniform over the file, or within its first 4 KiB, where
the seal, HDF5 superblock and root metadata live), runs one command that reads it, then
restores the bytes. The verdict the parent checks: exit 0 with the reference output, or exit
2 with one line naming the damaged file, never a traceback, nothing written at the target.
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from occplan_cli.app import app
from tests.artifact_diff import artifact_differences


def commands(files: dict[str, Path], out: Path) -> dict[str, list[list[str]]]:
    """Every command that reads each artifact kind (the damaged file is ``files[kind]``)."""
    f, m, maps, sk, pl = (str(files[k]) for k in ("frames", "model", "maps", "skeleton", "plans"))
    o = str(out)
    return {
        "frames": [["show", f, "--index", "1", "-o", o + ".png"], ["skeletonize", "--map", f, "--out", o],
                   ["plan", "--map", f, "--out", o, "--split", "val"], ["inpaint", "--fill", "nearest", "--frames", f,
                   "--out", o, "--split", "all"], ["inpaint", "--model", m, "--frames", f, "--out", o, "--split", "all",
                   "--device", "cpu"], ["train", "--model", "pix2pix", "--frames", f, "--out", o, "--epochs", "1",
                   "--device", "cpu"]],
        "maps": [["skeletonize", "--map", maps, "--out", o], ["plan", "--map", maps, "--out", o, "--split", "val"],
                 ["clean", maps, "--out", o]],
        "skeleton": [["plan", "--map", f, "--skeleton", sk, "--out", o, "--split", "val"]],
        "plans": [["score", "--plans", pl, "--out", o, "--split", "all"], ["show", f, "--index", "1", "--plan", pl,
                  "-o", o + ".png"]],
        "model": [["inpaint", "--model", m, "--frames", f, "--out", o, "--split", "val", "--device", "cpu"]],
    }  # fmt: skip


def _outputs(out: Path) -> list[Path]:
    return [p for p in (out, Path(str(out) + ".png"), out / "score.h5") if p.exists()]


def _clear(out: Path) -> None:
    for p in (out, Path(str(out) + ".png"), Path(str(out) + ".parts")):
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
    run_dir = out.with_name(out.stem + ".run")
    if run_dir.exists():
        shutil.rmtree(run_dir)


def _same(a: Path, b: Path) -> bool:
    if a.suffix == ".png" or b.suffix == ".png":
        return a.read_bytes() == b.read_bytes()
    return not artifact_differences(a, b)


def run(manifest: Path, cases: int, seed: int) -> None:
    spec = json.loads(manifest.read_text())
    files = {k: Path(v) for k, v in spec["files"].items()}
    work = Path(spec["work"])
    runner = CliRunner()
    out = work / "out"
    cmds = commands(files, out)
    reference: dict[tuple[str, int], list[Path]] = {}
    for kind, cs in cmds.items():  # outputs of every command on intact files
        for j, c in enumerate(cs):
            _clear(out)
            res = runner.invoke(app, c, env={"COLUMNS": "250"})
            assert res.exit_code == 0, (c, res.output)
            keep = work / f"ref_{kind}_{j}"
            keep.mkdir(exist_ok=True)
            reference[(kind, j)] = [Path(shutil.copy(p, keep / p.name)) for p in _outputs(out) if p.is_file()]
    rng = np.random.default_rng(seed)
    kinds = list(cmds)
    for i in range(cases):
        kind = kinds[i % len(kinds)]
        j = int(rng.integers(len(cmds[kind])))
        target = files[kind]
        size = target.stat().st_size
        near_head = rng.random() < 0.25
        offsets = sorted(
            {int(rng.integers(0, min(size, 4096) if near_head else size)) for _ in range(rng.integers(1, 5))}
        )
        print(json.dumps({"start": i, "kind": kind, "command": j, "offsets": offsets}), flush=True)
        _clear(out)
        with open(target, "r+b") as fh:
            saved = []
            for off in offsets:
                fh.seek(off)
                b = fh.read(1)
                saved.append(b)
                fh.seek(off)
                fh.write(bytes([b[0] ^ int(rng.integers(1, 256))]))
        try:
            res = runner.invoke(app, cmds[kind][j], env={"COLUMNS": "250"})
        finally:
            with open(target, "r+b") as fh:
                for off, b in zip(offsets, saved, strict=True):
                    fh.seek(off)
                    fh.write(b)
        text = res.output
        traceback = "Traceback" in text or (res.exception is not None and not isinstance(res.exception, SystemExit))
        produced = _outputs(out)
        same = res.exit_code == 0 and len(produced) == len(reference[(kind, j)]) and all(
            _same(a, b) for a, b in zip(sorted(produced), sorted(reference[(kind, j)]), strict=True)
        )  # fmt: skip
        print(json.dumps({"case": i, "kind": kind, "command": j, "offsets": offsets, "code": res.exit_code,
                          "lines": len(text.strip().splitlines()), "names_file": str(target) in text,
                          "traceback": bool(traceback), "wrote": [str(p) for p in produced], "same": same,
                          "text": text[-400:]}), flush=True)  # fmt: skip


if __name__ == "__main__":
    run(Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]))
