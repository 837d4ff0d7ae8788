"""Godard et al.'s flip post-processing (monodepth's ``post_process_disparity``)."""

import numpy as np
import pytest
import torch

from depthstream.geometry.postprocess import edge_masks, post_process_disparity, predict_with_flip


def monodepth_reference(disp: np.ndarray) -> np.ndarray:
    """monodepth_main.py's post_process_disparity on a ``(2, h, w)`` array, transcribed."""
    _, h, w = disp.shape
    l_disp = disp[0]
    r_disp = np.fliplr(disp[1])
    m_disp = 0.5 * (l_disp + r_disp)
    l, _ = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))  # noqa: E741 (monodepth's name)
    l_mask = 1.0 - np.clip(20 * (l - 0.05), 0, 1)
    r_mask = np.fliplr(l_mask)
    return r_mask * l_disp + l_mask * r_disp + (1.0 - l_mask - r_mask) * m_disp


def test_symmetric_input_is_left_unchanged():
    half = torch.rand(2, 1, 8, 20)
    disp = torch.cat([half, half.flip(-1)], -1)  # horizontally symmetric, 40 columns
    assert torch.equal(disp, disp.flip(-1))
    torch.testing.assert_close(post_process_disparity(disp, disp), disp)
    # more generally: a flip-equivariant prediction (d_f = flip(d)) is a fixed point
    any_disp = torch.rand(2, 1, 8, 40)
    torch.testing.assert_close(post_process_disparity(any_disp, any_disp.flip(-1)), any_disp)


def test_edge_ramps_and_middle_mean():
    w = 101  # l = j / 100: the left 5 % is columns 0-5, the ramp ends at column 10
    a, b = 0.2, 0.6
    disp = torch.full((1, 1, 3, w), a)
    flipped_input = torch.full((1, 1, 3, w), b)  # flipped back it is still b
    out = post_process_disparity(disp, flipped_input)[0, 0, 0]
    assert torch.allclose(out[:6], torch.tensor(b))  # left 5 %: the flipped prediction
    assert torch.allclose(out[-6:], torch.tensor(a))  # right 5 %: the direct prediction
    assert torch.allclose(out[10:91], torch.tensor((a + b) / 2))  # middle: the mean
    j = 8  # on the ramp: l_mask = 1 - 20 (0.08 - 0.05) = 0.4
    assert out[j].item() == pytest.approx(0.4 * b + 0.6 * (a + b) / 2)


def test_matches_monodepths_numpy_code():
    disp = torch.rand(1, 1, 6, 57, dtype=torch.float64)
    flipped_input = torch.rand(1, 1, 6, 57, dtype=torch.float64)
    reference = monodepth_reference(torch.cat([disp, flipped_input])[:, 0].numpy())
    np.testing.assert_allclose(
        post_process_disparity(disp, flipped_input)[0, 0].numpy(), reference, rtol=1e-12
    )


def test_edge_masks():
    l_mask, r_mask = edge_masks(201)
    pos = torch.linspace(0, 1, 201)
    assert torch.equal(l_mask[pos <= 0.05], torch.ones(int((pos <= 0.05).sum())))
    assert torch.equal(l_mask[pos >= 0.1], torch.zeros(int((pos >= 0.1).sum())))
    assert torch.equal(r_mask, l_mask.flip(0))
    assert ((l_mask + r_mask) <= 1).all()


def test_predict_with_flip_calls_the_model_once_on_both_images():
    calls = []

    def channel_mean(x):  # flip-equivariant "network"
        calls.append(x.shape[0])
        return x.mean(1, keepdim=True)

    image = torch.rand(3, 3, 8, 30)
    torch.testing.assert_close(predict_with_flip(channel_mean, image), image.mean(1, keepdim=True))
    assert calls == [6]

    def column_ramp(x):  # ignores the image: predicts u / W for every input
        return torch.linspace(0, 1, x.shape[-1]).expand(x.shape[0], 1, x.shape[-2], -1)

    out = predict_with_flip(column_ramp, torch.rand(1, 3, 4, 30))
    ramp = torch.linspace(0, 1, 30).expand(1, 1, 4, 30)
    torch.testing.assert_close(out, post_process_disparity(ramp, ramp))
    assert out[0, 0, 0, 0].item() == pytest.approx(1.0)  # left edge: the flipped-back ramp, 1 - 0
    assert out[0, 0, 0, 15].item() == pytest.approx(0.5)  # middle: mean of u/W and 1 - u/W


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="one shape"):
        post_process_disparity(torch.rand(1, 1, 4, 8), torch.rand(1, 1, 4, 9))
    with pytest.raises(ValueError, match=r"\(2B, 1, H, W\)"):
        predict_with_flip(lambda x: x, torch.rand(1, 3, 4, 8))
