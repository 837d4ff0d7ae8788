"""One masked mean, one crop resolution, one home for SCARED's constants.

Each former copy's definition is replayed here and the shared helper must equal it bit for
bit, so merging them changed no number.
"""

import math

import numpy as np
import pytest
import torch

from depthstream.losses.masked import masked_mean


def test_weighted_form_is_the_former_endoscopic_mean():
    # the former losses/appearance.py masked_mean: (x * M).sum() / (M.sum() + 1e-7), M detached
    g = torch.Generator().manual_seed(0)
    x = torch.rand(2, 1, 5, 7, generator=g)
    m = (torch.rand(2, 1, 5, 7, generator=g) > 0.4).float().requires_grad_()
    got = masked_mean(x, m)
    assert torch.equal(got, (x * m.detach()).sum() / (m.detach().sum() + 1e-7))
    assert not got.requires_grad  # the mask is a weight, never trained through
    assert torch.equal(masked_mean(x), x.mean())
    assert masked_mean(x, torch.zeros_like(x)) == 0.0


def test_selecting_form_is_the_former_supervised_mean():
    # the former losses/supervised.py _masked_mean: where-sum over the mask / max(count, 1)
    g = torch.Generator().manual_seed(1)
    x = torch.rand(2, 1, 5, 7, generator=g)
    m = torch.rand(2, 1, 5, 7, generator=g) > 0.4
    expected = torch.where(m, x, x.new_zeros(())).sum() / m.sum().clamp_min(1).to(x.dtype)
    assert torch.equal(masked_mean(x, m, eps=None), expected)
    assert math.isclose(float(masked_mean(x, m, eps=None)), float(x[m].mean()), rel_tol=1e-6)
    x_nan = torch.where(m, x, torch.tensor(float("nan")))
    assert torch.equal(masked_mean(x_nan, m, eps=None), expected)  # NaN outside the mask stays out
    assert masked_mean(x, torch.zeros_like(m), eps=None) == 0.0  # no pixel: 0, not NaN


def test_supervised_losses_use_the_selecting_form():
    from depthstream.losses.supervised import masked_l1, masked_l2

    g = torch.Generator().manual_seed(2)
    pred, gt = torch.rand(1, 1, 4, 6, generator=g), torch.rand(1, 1, 4, 6, generator=g)
    m = gt > 0.5
    assert torch.equal(masked_l1(pred, gt, m), masked_mean((pred - gt).abs(), m, eps=None))
    assert torch.equal(masked_l2(pred, gt, m), masked_mean((pred - gt) ** 2, m, eps=None))


def test_the_runner_resolves_its_crop_where_the_metrics_do():
    from depthstream.config import EvalConfig
    from depthstream.evaluation.metrics import (
        MetricsAccumulator,
        compute_depth_metrics,
        garg_crop_mask,
    )
    from depthstream.evaluation.runner import _score

    rng = np.random.default_rng(3)
    gt = rng.uniform(1.0, 70.0, size=(37, 61))
    pred = gt * rng.uniform(0.8, 1.2, size=gt.shape)
    for crop, mask in (("garg", garg_crop_mask(*gt.shape)), ("none", None)):
        got = _score(MetricsAccumulator(), pred, gt, "s", EvalConfig(crop=crop))
        expected = compute_depth_metrics(pred, gt, min_depth=1e-3, max_depth=80.0, crop=mask)
        assert got == expected
    with pytest.raises(ValueError, match="crop must be"):
        compute_depth_metrics(pred, gt, crop="gargle")


def test_scared_constants_live_with_the_scared_layout():
    from depthstream.data.formats import scared
    from depthstream.data.synth import endoscopy as synth
    from depthstream.evaluation import endoscopy

    # AF-SfMLearner (https://github.com/ShuweiShao/AF-SfMLearner) evaluate_depth.py: evaluate():
    # MIN_DEPTH = 1e-3, MAX_DEPTH = 150
    assert (scared.SCARED_MIN_DEPTH, scared.SCARED_MAX_DEPTH) == (1e-3, 150)
    assert endoscopy.SCARED_MIN_DEPTH is scared.SCARED_MIN_DEPTH
    assert endoscopy.SCARED_MAX_DEPTH is scared.SCARED_MAX_DEPTH
    cfg = endoscopy.scared_eval_config()
    assert (cfg.min_depth, cfg.max_depth) == (scared.SCARED_MIN_DEPTH, scared.SCARED_MAX_DEPTH)
    assert synth.SCARED_SIZE is scared.SCARED_SIZE
    np.testing.assert_allclose(synth.endoscopy_intrinsics(*scared.SCARED_SIZE), synth.SCARED_K)
