"""Networks whose outputs have the frames' size (issue 43): the half-size cores, their full-size
branches, and the quick preset's 'work size = the frames' own'."""

import numpy as np
import pytest
import torch

from stages.models.common import N_CLASSES, N_KNOWN, encode_input, init_weights
from stages.models.data import load_pairs, pool_classes, work_size
from stages.models.full_size import HalfSizeGenerator, ScoreRefiner, pool_classes_torch
from stages.models.pix2pixhd import GeneratorConfig, LocalEnhancer
from stages.models.registry import PRESETS, build_model, model_config, model_names


def _sparse_scans(n: int, px: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.where(rng.random((n, px, px)) < 0.3, rng.integers(1, N_CLASSES, (n, px, px)), 0).astype(np.uint8)


def test_torch_pooling_is_the_training_datas_pooling():
    """The half-size core sees the scan pooled exactly as 128 px training data was (most frequent
    known class of each 2 x 2 block, ties to the lower id, unknown only for an empty block)."""
    scans = _sparse_scans(4, 64)
    scans[0, :2, :2] = [[3, 5], [0, 0]]  # a tie: the lower id wins
    scans[1, :2, :2] = 0  # nothing seen: unknown
    want = pool_classes(scans, 2)
    got = pool_classes_torch(torch.from_numpy(scans).long()).numpy()
    np.testing.assert_array_equal(got, want)
    assert got[0, 0, 0] == 3 and got[1, 0, 0] == 0


def test_a_fresh_refiner_is_bilinear_upsampling_and_learns_from_the_full_size_scan():
    torch.manual_seed(0)
    refiner = ScoreRefiner(N_KNOWN, width=8)
    init_weights(refiner)
    x = encode_input(torch.from_numpy(_sparse_scans(2, 32)).long())
    half = torch.randn(2, N_KNOWN, 16, 16)
    out = refiner(x, half)
    up = torch.nn.functional.interpolate(half, size=(32, 32), mode="bilinear", align_corners=False)
    assert out.shape == (2, N_KNOWN, 32, 32)
    assert float((out - up).std()) < 0.5 * float(up.std())  # the residual starts smaller than the scores
    out.sum().backward()
    assert all(p.grad is not None for p in refiner.parameters())


@pytest.mark.parametrize("name", ["ours", "pix2pixhd", "pix2pix", "deepfillv2"])
def test_every_quick_model_outputs_the_frames_size_and_sees_its_detail(name):
    """What resampling a 128 px output cannot do: a detail of the 256 px scan that the pooled scan
    does not show (one pixel of a 2 x 2 block whose majority class stays the same) changes the
    output at an unseen pixel beside it (so not through DeepFill's compositing of seen pixels)."""
    torch.manual_seed(0)
    model = build_model(name, model_config(name, "quick")).eval()
    x = torch.from_numpy(_sparse_scans(1, 256, seed=1)).long()
    x[0, 96:108, 96:108] = 0
    x[0, 100:104, 100:104] = 1  # road, seen, in an unseen square
    y = x.clone()
    y[0, 101, 101] = 9  # a car in one pixel: its 2 x 2 block stays road in the pooled scan
    assert torch.equal(pool_classes_torch(x), pool_classes_torch(y))
    with torch.no_grad():
        sx, sy = model.scores(x), model.scores(y)
    assert sx.shape == (1, N_KNOWN, 256, 256)
    assert float((sx - sy)[0, :, 101, 104].abs().max()) > 1e-6, name


def test_quick_preset_trains_at_the_frames_size(tiny_frames):
    """work_px 0 = the frames' own size: 128 px frames give 128 px pairs, no pooling."""
    assert PRESETS["quick"].train.work_px == 0
    assert work_size(0, 256) == 256 and work_size(128, 256) == 128
    x, y, geom = load_pairs([tiny_frames], "train", 0)
    assert x.shape[-1] == geom.size_px and y.shape == x.shape
    x128, _, _ = load_pairs([tiny_frames], "train", geom.size_px // 2)
    assert x128.shape[-1] == geom.size_px // 2


def test_half_size_generator_trains_both_parts():
    torch.manual_seed(0)
    core = torch.nn.Conv2d(N_CLASSES, N_KNOWN, 3, padding=1)
    g = HalfSizeGenerator(core, N_KNOWN, width=4)
    x = encode_input(torch.from_numpy(_sparse_scans(2, 16)).long())
    out = g(x)
    assert out.shape == (2, N_KNOWN, 16, 16)
    out.square().mean().backward()
    assert core.weight.grad is not None and float(core.weight.grad.abs().sum()) > 0
    assert all(p.grad is not None for p in g.refiner.parameters())


def test_local_enhancer_kernel_and_blocks_follow_the_config():
    cfg = GeneratorConfig(N_CLASSES, N_KNOWN, ngf=8, n_downsample=2, n_blocks=1, local_enhancer=True,
                          local_kernel=3, local_blocks=1)  # fmt: skip
    le = LocalEnhancer(cfg)
    assert le.down[1].kernel_size == (3, 3)
    assert sum(type(m).__name__ == "ResnetBlock" for m in le.up) == 1
    with pytest.raises(ValueError, match="odd"):
        LocalEnhancer(GeneratorConfig(N_CLASSES, N_KNOWN, ngf=8, local_enhancer=True, local_kernel=4))


def test_old_128_px_model_configs_still_load():
    """A model file of issue 25's quick preset holds no full-size keys: it loads as the 128 px
    network it was (the new keys default to off)."""
    from stages.models.registry import config_from_dict

    for name in model_names():
        cfg = config_from_dict(name, {})
        assert not getattr(cfg, "local_enhancer", False) and not getattr(cfg, "refiner_width", 0)
