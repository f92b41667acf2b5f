"""Released weights: a model file of the generator alone, its manifest, and how both are checked."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from stages.core.errors import InputError
from stages.io.model_artifact import model_parts, read_model, write_model
from stages.models.inference import predict_maps
from stages.models.registry import TrainConfig, build_model, model_config, model_names
from stages.pipelines import release as R
from stages.pipelines.models import load_trained
from tests.conftest import TINY_GEOM
from tests.sealing import edited
from tests.test_models import TINY

CPU = torch.device("cpu")


def _training_file(out: Path, name: str, seed: int = 0) -> Path:
    """A training file (generator, discriminator, heads) of a tiny, randomly initialised model."""
    torch.manual_seed(seed)
    cfg = model_config(name, "quick", **TINY[name])
    model = build_model(name, cfg)
    log = [{"epoch": 0, "val_road_iou_unknown": 0.5, "val_branch_f1_pct": float("nan")}]
    params = {"model": name, "preset": "quick", "command": "occplan train", "commit": "abc123",
              "sequences": [{"source": "synthetic", "seq": 0, "root": "r"}]}  # fmt: skip
    write_model(out, name, asdict(cfg), asdict(TrainConfig()), model.state_dict(), TINY_GEOM, log, params,
                [{"path": "data/frames_seq00.h5", "sha256": "0" * 64}])  # fmt: skip
    return out


def _scans(n: int = 3, px: int = 32, seed: int = 1) -> np.ndarray:
    """KITTI-360 id scans: road (7), sidewalk (8) and building (11) seen, the rest unknown (0)."""
    rng = np.random.default_rng(seed)
    ids = rng.choice(np.array([7, 8, 11], np.uint8), size=(n, px, px))
    return np.where(rng.random((n, px, px)) < 0.4, ids, 0).astype(np.uint8)


@pytest.mark.parametrize("name", model_names())
def test_a_released_file_holds_the_generator_alone_and_predicts_as_the_trained_one(tmp_path, name):
    trained = _training_file(tmp_path / "m.h5", name)
    out = tmp_path / "r.h5"
    R.release_model_file(trained, out, half=False)
    assert model_parts(out) == "generator" and model_parts(trained) == "training"
    state = read_model(out)[3]
    assert state and all(k.startswith("generator.") for k in state)
    assert out.stat().st_size < trained.stat().st_size
    a, b = load_trained(trained, CPU)[0], load_trained(out, CPU)[0]
    ids_a, road_a = predict_maps(a, _scans(), 0, CPU)
    ids_b, road_b = predict_maps(b, _scans(), 0, CPU)
    assert np.array_equal(ids_a, ids_b) and np.array_equal(road_a, road_b)  # float32: bit for bit
    # Half precision: the stored weights are float16, loaded into float32, predicting nearly the same.
    half = tmp_path / "h.h5"
    R.release_model_file(trained, half, half=True)
    with h5py.File(half) as f:
        kinds = set()
        f["weights"].visititems(lambda _, o: kinds.add(o.dtype.str) if isinstance(o, h5py.Dataset) else None)
    assert "<f2" in kinds and "<f4" not in kinds
    ids_h, _ = predict_maps(load_trained(half, CPU)[0], _scans(), 0, CPU)
    assert (ids_h == ids_a).mean() > 0.95


def test_weights_and_config_hashes_follow_the_numbers_not_the_file(tmp_path):
    trained = _training_file(tmp_path / "m.h5", "pix2pixhd")
    for run in ("a", "b"):
        R.release_model_file(trained, tmp_path / f"{run}.h5", half=False)
    ea, eb = (R.release_entry(tmp_path / f"{run}.h5", None) for run in ("a", "b"))
    assert (ea["weights_sha256"], ea["config_sha256"]) == (eb["weights_sha256"], eb["config_sha256"])
    assert ea["trained_by"]["commit"] == "abc123" and ea["training_sequences"][0]["seq"] == 0
    assert ea["val"] == {"road_iou_unknown": 0.5, "branch_f1_pct": None}  # NaN is no JSON number: null
    # One weight one ulp away, or another seed, is another hash: the check can say "different".
    state = read_model(tmp_path / "a.h5")[3]
    key = next(k for k, t in state.items() if t.is_floating_point() and t.numel() > 1)
    nudged = dict(state)
    nudged[key] = state[key].clone()
    nudged[key].view(-1)[0] = torch.nextafter(nudged[key].view(-1)[0], torch.tensor(1e9))
    assert R.weights_sha256(nudged) != ea["weights_sha256"]
    other = _training_file(tmp_path / "m2.h5", "pix2pixhd", seed=1)
    R.release_model_file(other, tmp_path / "c.h5", half=False)
    assert R.release_entry(tmp_path / "c.h5", None)["weights_sha256"] != ea["weights_sha256"]
    _, cfg, tcfg, *_ = read_model(tmp_path / "a.h5")
    assert R.config_sha256("pix2pixhd", cfg, {**tcfg, "seed": 1}) != ea["config_sha256"]


def _release_dir(tmp_path: Path, seed: int = 0) -> tuple[Path, R.ReleaseResult]:
    released = {}
    for name in ("pix2pixhd", "ours"):
        trained = _training_file(tmp_path / f"{name}.train.h5", name, seed=seed)
        released[name] = tmp_path / "rel" / f"{name}.h5"
        R.release_model_file(trained, released[name], half=False)
    cal = tmp_path / "cal"
    cal.mkdir(exist_ok=True)
    return tmp_path / "weights", R.write_release(tmp_path / "weights", released, {}, cpu="test cpu")


def test_write_release_writes_a_manifest_and_says_when_a_retraining_changed_the_weights(tmp_path):
    out, res = _release_dir(tmp_path)
    assert not res.previous and res.changed == {}
    manifest = R.read_manifest(out)
    assert set(manifest["models"]) == {"pix2pixhd", "ours"} and manifest["cpu"] == "test cpu"
    models, cals = R.released_files(out, ["ours", "pix2pixhd"])
    assert models["ours"] == out / "ours.h5" and cals == {}
    _, again = _release_dir(tmp_path)  # the same training again: the same hashes
    assert again.previous and again.changed == {}
    _, other = _release_dir(tmp_path, seed=3)  # another training: both models differ, and say so
    assert set(other.changed) == {"pix2pixhd", "ours"} and "weights_sha256" in other.changed["ours"]


def test_a_release_over_its_size_limits_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(R, "MAX_FILE_BYTES", 1000)
    with pytest.raises(InputError, match="over the 1,000 a released file may weigh"):
        _release_dir(tmp_path)
    monkeypatch.setattr(R, "MAX_FILE_BYTES", 10_000_000)
    monkeypatch.setattr(R, "MAX_SET_BYTES", 100_000)
    with pytest.raises(InputError, match="of a set"):
        _release_dir(tmp_path)


def test_released_files_are_checked_against_the_manifest(tmp_path):
    with pytest.raises(InputError, match="not a release folder"):
        R.released_files(tmp_path, ["ours"])
    out, _ = _release_dir(tmp_path)
    with pytest.raises(InputError, match="has no released deepfillv2"):
        R.released_files(out, ["deepfillv2"])
    with edited(out / "ours.h5") as f:  # re-sealed: a valid model file, but not the one released
        f.attrs["log"] = "[]"
    with pytest.raises(InputError, match="ours.h5: is not the file manifest.json lists"):
        R.released_files(out, ["ours"])
    (out / "pix2pixhd.h5").unlink()
    with pytest.raises(InputError, match="pix2pixhd.h5: is missing"):
        R.released_files(out, ["pix2pixhd"])
    (out / R.MANIFEST).write_text(json.dumps({"format": R.MANIFEST_FORMAT, "version": 1, "models": {"ours": 3}}))
    with pytest.raises(InputError, match="is damaged"):
        R.read_manifest(out)
    (out / R.MANIFEST).write_text("{")
    with pytest.raises(InputError, match="is not a JSON manifest"):
        R.read_manifest(out)


def test_a_generator_file_holding_other_networks_or_a_bad_parts_value_is_refused(tmp_path):
    trained = _training_file(tmp_path / "m.h5", "ours")
    with edited(trained) as f:
        f.attrs["parts"] = "generator"
    with pytest.raises(InputError, match="holds the generator alone but has weights of other networks"):
        read_model(trained)
    with edited(trained) as f:
        f.attrs["parts"] = "half"
    with pytest.raises(InputError, match="its parts attribute is 'half'"):
        read_model(trained)
    out = tmp_path / "r.h5"
    R.release_model_file(_training_file(tmp_path / "m2.h5", "ours"), out, half=False)
    with edited(out) as f:  # a generator file that lost a generator weight: refused, not half loaded
        del f["weights/generator"][next(iter(f["weights/generator"]))]
    with pytest.raises(InputError, match="missing"):
        load_trained(out, CPU)
    with pytest.raises(InputError, match="is a training file"):
        R.release_entry(tmp_path / "m2.h5", None)


def _cli(*args: object) -> subprocess.CompletedProcess:
    res = subprocess.run([sys.executable, "-m", "occplan_cli", *map(str, args)], capture_output=True, text=True,
                         timeout=300, env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"})  # fmt: skip
    res.stderr = " ".join((res.stdout + res.stderr).split())  # the console writes to stderr
    return res


def test_release_cli_writes_a_generator_file_and_refuses_bad_input_in_one_line(tmp_path, tiny_frames):
    trained = _training_file(tmp_path / "m.h5", "pix2pix")
    res = _cli("release", "--model", trained, "--out", tmp_path / "r.h5")
    assert res.returncode == 0, res.stderr
    assert "released pix2pix" in res.stderr and "float16" in res.stderr  # auto: Pix2Pix is released in half precision
    res = _cli("release", "--model", trained, "--out", tmp_path / "r.h5")
    assert res.returncode == 2 and "already exists" in res.stderr
    res = _cli("release", "--model", trained, "--out", tmp_path / "f.h5", "--storage", "float32")
    assert res.returncode == 0 and "float32" in res.stderr
    res = _cli("release", "--model", tiny_frames, "--out", tmp_path / "x.h5")
    assert res.returncode == 2 and "Traceback" not in res.stderr and str(tiny_frames.name) in res.stderr
    assert not (tmp_path / "x.h5").exists()
    res = _cli("release", "--model", trained, "--out", trained, "--force")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    assert model_parts(trained) == "training"  # the input is never overwritten


def test_reproduce_refuses_a_missing_release_and_contradicting_options(tmp_path):
    res = _cli("reproduce", "--from-weights", tmp_path / "nowhere", "--results", tmp_path / "res", "--data",
               tmp_path / "d", "--synth-frames", "10")  # fmt: skip
    assert res.returncode == 2 and "not a release folder" in res.stderr and "Traceback" not in res.stderr
    res = _cli("reproduce", "--from-weights", tmp_path, "--write-weights", tmp_path / "w")
    assert res.returncode == 2 and "give one of them" in res.stderr
    res = _cli("reproduce", "--write-weights", tmp_path / "w", "--dataset", "semantickitti")
    assert res.returncode == 2 and "take no dataset" in res.stderr
