import json
import math
import os
import subprocess
import sys

import h5py
import numpy as np
import pytest
import torch

from stages.core.errors import InputError
from stages.core.map_quality import unseen_iou
from stages.models.common import (
    N_CLASSES,
    N_KNOWN,
    count_parameters,
    decode,
    encode_target,
    hinge_d_loss,
    hinge_g_loss,
    inpainting_l1,
    lsgan_loss,
    patch_nce_loss,
    straight_through,
)
from stages.models.data import expand_classes, pool_classes
from stages.models.pix2pix import PatchGan, PatchGanConfig, UnetConfig, UnetGenerator
from stages.models.pix2pixhd import GeneratorConfig, GlobalGenerator, LocalEnhancer
from stages.models.registry import SPECS, TrainConfig, build_model, model_config, model_names
from stages.models.training import lr_factor, train
from tests.sealing import edited

#: The smallest network of each model that still trains a step (its spec says so).
TINY = {name: dict(SPECS[name].tiny) for name in model_names()}


def test_reference_parameter_counts():
    assert count_parameters(GlobalGenerator(GeneratorConfig(3, 3, 64, 4, 9))) == pytest.approx(182.5e6, rel=1e-3)
    assert count_parameters(UnetGenerator(UnetConfig(3, 3))) == pytest.approx(54.4e6, rel=1e-3)
    assert count_parameters(PatchGan(PatchGanConfig(6))) == pytest.approx(2.77e6, rel=1e-3)


def test_the_local_enhancer_adds_a_branch_of_half_the_config_s_width():
    """pix2pixHD's local generator: the global generator of width ngf (without its output conv)
    at half resolution plus a full-size branch of ngf / 2; hand-counted for the paper's widths,
    and at a quick preset's ngf of 16 a small addition, not a 64-channel generator."""
    g = 32  # the branch of the paper's ngf = 64
    conv = lambda cin, cout, k: cin * cout * k * k + cout  # noqa: E731
    branch = conv(3, g, 7) + conv(g, 2 * g, 3) + 3 * 2 * conv(2 * g, 2 * g, 3) + conv(2 * g, g, 3) + conv(g, 3, 7)
    global_g = count_parameters(GlobalGenerator(GeneratorConfig(3, 3, 64, 4, 9)))
    assert count_parameters(LocalEnhancer(GeneratorConfig(3, 3, 64, 4, 9, True))) == global_g - conv(64, 3, 7) + branch
    quick_global = count_parameters(GlobalGenerator(GeneratorConfig(N_CLASSES, N_KNOWN, 16, 3, 3)))
    quick_local = LocalEnhancer(GeneratorConfig(N_CLASSES, N_KNOWN, 16, 3, 3, True))
    assert quick_global < count_parameters(quick_local) < 1.1 * quick_global
    assert quick_local(torch.zeros(1, N_CLASSES, 64, 64)).shape == (1, N_KNOWN, 64, 64)
    with pytest.raises(ValueError, match="even ngf"):
        LocalEnhancer(GeneratorConfig(3, 3, 15, 2, 1, True))


@pytest.mark.parametrize("name", model_names())
def test_one_training_step_of_each_model(name):
    torch.manual_seed(0)
    model = build_model(name, model_config(name, "quick", **TINY[name]))
    x = torch.randint(0, N_CLASSES, (2, 32, 32))
    y = torch.randint(0, N_CLASSES, (2, 32, 32))
    og = torch.optim.Adam(model.generator_parameters(), lr=1e-3)
    od = torch.optim.Adam(model.discriminator_parameters(), lr=1e-3)
    before = [p.detach().clone() for p in model.generator_parameters()]
    loss, parts, fake = model("g", x, y)
    og.zero_grad()
    loss.backward()
    og.step()
    d_loss, d_parts = model("d", x, y, fake)
    od.zero_grad()
    d_loss.backward()
    od.step()
    assert math.isfinite(float(loss.detach())) and math.isfinite(float(d_loss.detach())) and parts and d_parts
    assert any(not torch.equal(a, b) for a, b in zip(before, model.generator_parameters(), strict=True))
    cls, road = model.predict(x)
    assert cls.shape == (2, 32, 32) and int(cls.min()) >= 1 and int(cls.max()) <= N_KNOWN
    assert float(road.min()) >= 0 and float(road.max()) <= 1


def test_inpainting_l1_ignores_unknown_pixels_and_has_gradient_on_known():
    x = torch.tensor([[[1, 0], [2, 0]]])  # two observed pixels (road, sidewalk), two unknown
    logits = torch.zeros(1, N_KNOWN, 2, 2, requires_grad=True)
    probs = torch.softmax(logits, dim=1)
    loss = inpainting_l1(probs, x)
    loss.backward()
    loss = loss.detach()
    g = logits.grad[0].abs().sum(dim=0)
    assert g[0, 0] > 0 and g[1, 0] > 0 and g[0, 1] == 0 and g[1, 1] == 0
    # Uniform probabilities: |1/K - 1| + (K-1)/K per observed pixel, averaged over the 2 of them.
    k = N_KNOWN
    assert float(loss) == pytest.approx((1 - 1 / k) + (k - 1) / k)
    other = probs.detach().clone()
    other[..., 0, 1] = torch.rand(k)
    assert float(inpainting_l1(other, x)) == pytest.approx(float(loss))


def test_patch_nce_hand_computed():
    q = torch.tensor([[[1.0, 0.0], [0.0, 1.0]]])
    k = torch.tensor([[[1.0, 0.0], [0.6, 0.8]]])
    tau = 0.5
    # Row 0: positive q0.k0 = 1, negative q0.k1 = 0.6; row 1: positive 0.8, negative q1.k0 = 0.
    ce0 = -math.log(math.exp(1 / tau) / (math.exp(1 / tau) + math.exp(0.6 / tau)))
    ce1 = -math.log(math.exp(0.8 / tau) / (math.exp(0.8 / tau) + math.exp(0.0 / tau)))
    assert float(patch_nce_loss(q, k, tau)) == pytest.approx((ce0 + ce1) / 2, rel=1e-6)
    qq, kk = q.clone().requires_grad_(True), k.clone().requires_grad_(True)
    patch_nce_loss(qq, kk, tau).backward()
    assert qq.grad is not None and kk.grad is None  # keys are detached


def test_gan_losses():
    assert float(lsgan_loss(torch.tensor([1.0, 0.0]), True)) == pytest.approx(0.5)
    assert float(lsgan_loss(torch.tensor([1.0, 0.0]), False)) == pytest.approx(0.5)
    assert float(hinge_d_loss(torch.tensor([2.0, 0.0]), torch.tensor([-2.0, 0.5]))) == pytest.approx(0.5 + 0.75)
    assert float(hinge_g_loss(torch.tensor([1.0, 3.0]))) == pytest.approx(-2.0)


def test_encoding_and_straight_through():
    y = torch.tensor([[[0, 1], [3, 11]]])
    onehot, known = encode_target(y)
    assert onehot.shape == (1, N_KNOWN, 2, 2) and known[0, 0].tolist() == [[0, 1], [1, 1]]
    assert decode(onehot[:, :, 1:, :])[0].tolist() == [[3, 11]]
    tied = torch.zeros(1, N_KNOWN, 1, 2)
    tied[0, [4, 7], 0, 0] = 1.0  # a tie: the first of the tied classes, as argmax gives
    scores = torch.randn(2, N_KNOWN, 8, 8)
    assert decode(tied)[0].tolist() == [[5, 1]] and torch.equal(decode(scores), scores.argmax(dim=1) + 1)
    p = torch.softmax(torch.randn(1, 4, 3, 3, requires_grad=True), dim=1)
    hard = straight_through(p)
    assert torch.allclose(hard.detach().sum(dim=1), torch.ones(1, 3, 3))
    assert torch.allclose(hard.detach(), hard.detach().round(), atol=1e-6)


def test_class_pooling_keeps_sparse_observations():
    a = np.zeros((1, 4, 4), np.uint8)
    a[0, 0, 0] = 1
    a[0, 2:, 2:] = 5
    a[0, 3, 3] = 2
    assert pool_classes(a, 2)[0].tolist() == [[1, 0], [0, 5]]
    assert expand_classes(pool_classes(a, 2), 2).shape == (1, 4, 4)


def test_schedule_and_iou():
    cfg = TrainConfig(epochs_constant=2, epochs_decay=2)
    assert [lr_factor(e, cfg) for e in range(4)] == [1.0, 1.0, pytest.approx(2 / 3), pytest.approx(1 / 3)]
    x = np.array([[0, 0, 1, 0]])
    y = np.array([[1, 2, 1, 0]])
    pred = np.array([[1, 1, 1, 1]])
    iou = unseen_iou(pred, x, y, N_KNOWN)
    assert iou["road_iou"] == pytest.approx(0.5) and iou["miou"] == pytest.approx(0.25)


def _tiny_data(n=6, px=32, seed=0):
    rng = np.random.default_rng(seed)
    y = np.where(rng.random((n, px, px)) < 0.5, 1, 2).astype(np.uint8)
    x = np.where(rng.random((n, px, px)) < 0.3, y, 0).astype(np.uint8)
    return x, y


def test_resume_is_bit_for_bit(tmp_path):
    cfg = TrainConfig(epochs_constant=1, epochs_decay=1, batch_size=2, work_px=32, seed=3)
    data = _tiny_data()

    def fresh():
        torch.manual_seed(cfg.seed)
        return build_model("ours", model_config("ours", "quick", **TINY["ours"]))

    straight = fresh()
    train(straight, data, None, cfg, tmp_path / "a", device=torch.device("cpu"))
    first = fresh()
    train(first, data, None, cfg, tmp_path / "b", device=torch.device("cpu"), epochs=1)
    resumed = fresh()
    train(resumed, data, None, cfg, tmp_path / "b", device=torch.device("cpu"), resume=True)
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert (tmp_path / "b" / "losses.csv").read_text().count("\n") == 3  # header + 2 epochs

    # A crash in the middle of an epoch: the next run continues from the mid-epoch checkpoint.
    calls = []

    def crash_at_second_step(done, total, info):
        calls.append(done)
        if len(calls) == 2:
            raise KeyboardInterrupt

    crashed = fresh()
    with pytest.raises(KeyboardInterrupt):
        train(crashed, data, None, cfg, tmp_path / "c", device=torch.device("cpu"), checkpoint_every_s=0.0,
              progress=crash_at_second_step)  # fmt: skip
    state = torch.load(tmp_path / "c" / "last.pt", weights_only=True)
    assert (state["epoch"], state["batches_done"]) == (0, 1)
    resumed = fresh()
    res = train(resumed, data, None, cfg, tmp_path / "c", device=torch.device("cpu"), resume=True)
    for (k, a), b in zip(straight.state_dict().items(), resumed.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
    assert res.log == json.loads(torch.load(tmp_path / "a" / "last.pt", weights_only=True)["log"])


def test_cpu_training_runs_bf16_only_where_the_cpu_runs_it_natively(tmp_path, monkeypatch):
    """Emulated bf16 is several times slower than fp32: a config that asks for bf16 trains in fp32
    on such a CPU, exactly as a config that does not ask; where bf16 is native it is used."""
    import stages.models.training as T

    cpu = torch.device("cpu")
    cfg = TrainConfig(epochs_constant=1, epochs_decay=0, batch_size=2, work_px=32, seed=3, cpu_bf16=True)
    data = _tiny_data(n=4)

    def trained(c, native, where):
        monkeypatch.setattr(T, "cpu_bf16_native", lambda: native)
        torch.manual_seed(c.seed)
        m = build_model("ours", model_config("ours", "quick", **TINY["ours"]))
        train(m, data, None, c, tmp_path / where, device=cpu)
        return m.state_dict()

    monkeypatch.setattr(T, "cpu_bf16_native", lambda: False)
    assert T.training_precision(cfg, cpu) == "fp32"
    monkeypatch.setattr(T, "cpu_bf16_native", lambda: True)
    assert T.training_precision(cfg, cpu) == "bf16"
    assert T.training_precision(TrainConfig(cpu_bf16=False), cpu) == "fp32"
    asked_fp32 = trained(TrainConfig(epochs_constant=1, epochs_decay=0, batch_size=2, work_px=32, seed=3), True, "a")
    emulated = trained(cfg, False, "b")
    native = trained(cfg, True, "c")
    assert all(torch.equal(a, b) for a, b in zip(asked_fp32.values(), emulated.values(), strict=True))
    assert not all(torch.equal(a, b) for a, b in zip(asked_fp32.values(), native.values(), strict=True))


def test_overfit_eight_frames_reaches_road_iou_09(tiny_frames):
    from stages.models.data import load_pairs

    x, y, _ = load_pairs([tiny_frames], "train", 128)
    x, y = torch.from_numpy(x[:8]).long(), torch.from_numpy(y[:8]).long()
    torch.manual_seed(0)
    model = build_model("ours", model_config("ours", "quick"))
    og = torch.optim.Adam(model.generator_parameters(), lr=1e-3, betas=(0.5, 0.999))
    od = torch.optim.Adam(model.discriminator_parameters(), lr=1e-3, betas=(0.5, 0.999))
    for _ in range(90):  # the street scenes (parked cars on the road) take longer to fit than a lawn town
        loss, _, fake = model("g", x, y)
        og.zero_grad()
        loss.backward()
        og.step()
        d_loss, _ = model("d", x, y, fake)
        od.zero_grad()
        d_loss.backward()
        od.step()
    pred = decode(model.scores(x)).numpy()
    t = y.numpy()
    sel = t > 0
    iou = ((pred == 1) & (t == 1) & sel).sum() / (((pred == 1) | (t == 1)) & sel).sum()
    assert iou >= 0.9


def _run_cli(*args, cwd=None, timeout=600):
    cmd = [sys.executable, "-m", "occplan_cli", *map(str, args)]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=timeout)
    res.stderr = " ".join(res.stderr.split())  # rich wraps lines at 80 columns when not on a terminal
    return res


def test_train_and_inpaint_cli(tiny_frames, tmp_path):
    out = tmp_path / "m.h5"
    res = _run_cli("train", "--model", "pix2pix", "--frames", tiny_frames, "--out", out, "--epochs", "1")
    assert res.returncode == 0, res.stderr
    assert "road IoU" in res.stderr
    with h5py.File(out) as f:
        assert f.attrs["schema"] == "occplan.model" and "weights" in f
        assert json.loads(f.attrs["params"])["precision"] in ("fp32", "bf16")  # the preset's on this CPU
        dtypes = []
        f["weights"].visititems(lambda _, obj: dtypes.append(obj.dtype) if isinstance(obj, h5py.Dataset) else None)
        assert dtypes and all(d.kind in "fiub" for d in dtypes)
    maps = tmp_path / "im.h5"
    res = _run_cli("inpaint", "--model", out, "--frames", tiny_frames, "--split", "all", "--out", maps, "--bf16")
    assert res.returncode == 0, res.stderr
    from stages.models.training import cpu_bf16_native

    note = "bf16 argmax agreement" if cpu_bf16_native() else "this CPU has no native bf16"
    assert "FPS at batch 1" in res.stderr and note in res.stderr
    # Its own training frames: one warning line, read from the model's provenance, and exit 0.
    assert res.stderr.count("warning:") == 1 and "sequence 0, which" in res.stderr, res.stderr
    from stages.pipelines.models import trained_on_warning

    elsewhere = {"source": "synthetic", "seq": 7, "root": str(tmp_path)}
    assert trained_on_warning(out, maps, elsewhere) is None  # another sequence, another file
    assert "sequence 7" in str(trained_on_warning(out, tiny_frames, elsewhere))  # the very file it trained on
    with h5py.File(tiny_frames) as g:
        root = json.loads(g.attrs["params"])["root"]
    with h5py.File(out) as f:
        assert json.loads(f.attrs["params"])["sequences"] == [{"source": "synthetic", "seq": 0, "root": root}]
    with h5py.File(maps) as f, h5py.File(tiny_frames) as g:
        assert f["pred"].shape == g["gt"].shape and f.attrs["fps"] > 0 and f.attrs["model"] == "Pix2Pix"
        known = g["lidar"][...] > 0
        # Observed pixels of the scan are kept where the model predicts them (most of them).
        assert (f["pred"][...][known] > 0).all()
    # Resume continues the run directory instead of starting over.
    res = _run_cli("train", "--model", "pix2pix", "--frames", tiny_frames, "--out", out, "--epochs", "2", "--resume")
    assert res.returncode == 0 and "for 1 epochs" in res.stderr, res.stderr


def test_inpaint_refuses_other_geometry_and_pickled_weights(tiny_frames, tmp_path, tiny_root):
    from stages.core.geometry import BevGeometry
    from stages.pipelines.render import render_sequence

    out = tmp_path / "m.h5"
    assert (
        _run_cli("train", "--model", "deepfillv2", "--frames", tiny_frames, "--out", out, "--epochs", "1").returncode
        == 0
    )
    other = tmp_path / "f64.h5"
    render_sequence(tiny_root, 0, other, geom=BevGeometry(size_px=64, m_per_px=1.6))
    res = _run_cli("inpaint", "--model", out, "--frames", other, "--out", tmp_path / "x.h5")
    assert res.returncode == 2 and "was trained on 128 px" in res.stderr and "Traceback" not in res.stderr
    with edited(out) as f:  # a pickle payload where a weight should be
        import pickle

        names = []
        f["weights"].visititems(lambda n, obj: names.append(n) if isinstance(obj, h5py.Dataset) else None)
        del f["weights"][names[0]]
        f["weights"][names[0]] = np.void(pickle.dumps({"evil": 1}))
    res = _run_cli("inpaint", "--model", out, "--frames", tiny_frames, "--out", tmp_path / "y.h5")
    assert res.returncode == 2 and "m.h5" in res.stderr


def test_torchrun_two_processes_on_cpu(tiny_frames, tmp_path):
    out = tmp_path / "ddp.h5"
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
           "-m", "occplan_cli", "train", "--model", "pix2pixhd", "--frames", str(tiny_frames), "--out", str(out),
           "--epochs", "1", "--device", "cpu"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    import json

    with h5py.File(out) as f:
        assert json.loads(f.attrs["params"])["world_size"] == 2


def test_model_file_must_match_the_class_table(tmp_path, tiny_frames):
    from stages.io.model_artifact import read_model

    out = tmp_path / "m.h5"
    assert (
        _run_cli("train", "--model", "pix2pix", "--frames", tiny_frames, "--out", out, "--epochs", "1").returncode == 0
    )
    with edited(out) as f:
        f.attrs["classes"] = "[]"
    with pytest.raises(InputError, match="another class set"):
        read_model(out)
    # The CLI says the same in one line, exit 2, and leaves the model file as it was.
    before = out.read_bytes()
    res = _run_cli("inpaint", "--model", out, "--frames", tiny_frames, "--out", tmp_path / "o.h5")
    assert res.returncode == 2 and "another class set" in res.stderr and "Traceback" not in res.stderr
    assert out.read_bytes() == before and not (tmp_path / "o.h5").exists()


def test_interrupted_inpaint_resumes_and_matches_an_uninterrupted_run(tiny_frames, tmp_path, monkeypatch):
    import stages.pipelines.models as mp
    from stages.io.maps import open_maps
    from stages.io.parts import FrameParts

    model = tmp_path / "m.h5"
    mp.train_model("pix2pix", [tiny_frames], model, epochs=1, device="cpu")
    whole = tmp_path / "whole.h5"
    mp.inpaint_file(model, tiny_frames, whole, split="all", device="cpu", fps_runs=1)

    monkeypatch.setattr(mp, "INPAINT_RANGE_FRAMES", 8)
    real_write, calls = FrameParts.write, []

    def crash_on_third(self, start, stop, arrays):
        calls.append(start)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real_write(self, start, stop, arrays)

    out = tmp_path / "im.h5"
    monkeypatch.setattr(FrameParts, "write", crash_on_third)
    with pytest.raises(KeyboardInterrupt):
        mp.inpaint_file(model, tiny_frames, out, split="all", device="cpu", fps_runs=1)
    assert not out.exists() and len(list((tmp_path / "im.h5.parts").iterdir())) == 2
    monkeypatch.setattr(FrameParts, "write", real_write)
    s = mp.inpaint_file(model, tiny_frames, out, split="all", device="cpu", fps_runs=1)
    assert s.resumed_frames == 16 and not (tmp_path / "im.h5.parts").exists()
    with open_maps(out) as a, open_maps(whole) as b:
        for name in ("pred", "road_prob", "frame"):
            assert np.array_equal(a[name][...], b[name][...]), name


def _crash_in_second_epoch(done, total, info):
    """A training progress callback that interrupts the run once its second epoch starts."""
    if info["epoch"] == 1:
        raise KeyboardInterrupt


def test_rerun_after_a_crash_continues_and_other_configurations_are_refused(tiny_frames, tmp_path):
    from stages.pipelines.models import train_model

    out = tmp_path / "m.h5"

    with pytest.raises(KeyboardInterrupt):
        train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", progress=_crash_in_second_epoch)
    assert not out.exists() and (tmp_path / "m.run" / "last.pt").exists()
    with pytest.raises(InputError, match="another training configuration"):
        train_model("pix2pix", [tiny_frames], out, epochs=2, batch_size=2, device="cpu")
    with pytest.raises(InputError, match="pix2pix model, not ours"):
        train_model("ours", [tiny_frames], out, epochs=2, device="cpu", run_dir=tmp_path / "m.run")
    resumed = []
    s = train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", on_resumed=resumed.append)
    assert resumed and s.epochs_run == 1 and out.exists()
    assert (tmp_path / "m.run" / "losses.csv").read_text().count("\n") == 3
    s = train_model("pix2pix", [tiny_frames], out, epochs=1, device="cpu", force=True)
    assert s.epochs_run == 1


def test_a_forced_rerun_continues_only_an_interrupted_run_of_the_same_configuration(tiny_frames, tmp_path):
    """What ``occplan reproduce`` does after a crash: replace the output, keep the epochs done."""
    from stages.pipelines.models import train_model

    out = tmp_path / "m.h5"

    with pytest.raises(KeyboardInterrupt):
        train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", progress=_crash_in_second_epoch)
    s = train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", force=True, continue_same_run=True)
    assert s.epochs_run == 1 and out.exists()
    # A finished run is not continued (its output is replaced for a reason the key may not see).
    s = train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", force=True, continue_same_run=True)
    assert s.epochs_run == 2
    # Nor is an interrupted run of another configuration: it is discarded, not refused.
    with pytest.raises(KeyboardInterrupt):
        train_model("pix2pix", [tiny_frames], out, epochs=2, device="cpu", force=True, progress=_crash_in_second_epoch)
    s = train_model("pix2pix", [tiny_frames], out, epochs=2, batch_size=2, device="cpu", force=True,
                    continue_same_run=True)  # fmt: skip
    assert s.epochs_run == 2


def test_deepfill_starts_seeing_its_input():
    """N(0, 0.02) left DeepFill's unnormalised gated stack with an output std of ~1e-14, and
    PyTorch's default init one whose part that varies over the image was ~0.001 (a constant of
    biases): either way the net started blind to its input. The gated-ELU init must give class
    scores that vary over the image at the scale of a logit."""
    for seed in (0, 1):
        torch.manual_seed(seed)
        model = build_model("deepfillv2", model_config("deepfillv2", "quick"))
        x = torch.randint(0, 12, (2, 256, 256))  # the frames' size: the quick stages run at half of it
        x[:, :, :128] = 0
        with torch.no_grad():
            _, _, coarse, refined = model._run(x)
        for scores in (coarse, refined):
            across_image = float(scores.std(dim=(2, 3)).mean())
            assert 0.1 < across_image < 10.0, (seed, across_image)


def test_deepfill_reconstruction_keeps_a_gradient_on_confidently_wrong_pixels():
    """The stall of DeepFill's L1 on class maps: at a saturated wrong pixel the L1 of the softmax
    has no gradient left, cross-entropy (the default) still pulls towards the target."""
    scores = torch.full((1, 4, 2, 2), -20.0)
    scores[:, 1] = 20.0  # every pixel is sure of class 1 ...
    target = torch.zeros(1, 4, 2, 2)
    target[:, 2] = 1.0  # ... and the target is class 2
    known = torch.ones(1, 1, 2, 2)
    grads = {}
    for recon in ("l1", "ce"):
        model = build_model("deepfillv2", model_config("deepfillv2", "quick", recon=recon))
        s = scores.clone().requires_grad_(True)
        model._reconstruction(s, target, known).backward()
        grads[recon] = float(s.grad.abs().max())
    assert grads["l1"] < 1e-6 < 0.1 < grads["ce"]
    with pytest.raises(ValueError, match="reconstruction loss"):
        build_model("deepfillv2", model_config("deepfillv2", "quick", recon="l2"))
