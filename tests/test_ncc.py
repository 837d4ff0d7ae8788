"""Normalised cross-correlation (paper eq. 13)."""

import numpy as np
import pytest
import torch

from depthstream.evaluation.ncc import ncc


@pytest.fixture
def images():
    g = torch.Generator().manual_seed(0)
    # smooth-ish texture so local windows are never flat
    base = torch.rand(2, 3, 32, 96, generator=g)
    base = torch.nn.functional.avg_pool2d(base, 3, stride=1, padding=1) + 0.1 * torch.rand(
        2, 3, 32, 96, generator=g
    )
    noise = torch.rand(2, 3, 32, 96, generator=g)
    return base.double(), noise.double()


@pytest.mark.parametrize("window", [None, 9])
def test_self_and_affine_brightness_give_one(images, window):
    img, _ = images
    assert torch.allclose(
        ncc(img, img, window=window), torch.ones(2, dtype=torch.float64), atol=1e-6
    )
    assert torch.allclose(
        ncc(img, 2.5 * img + 0.3, window=window), torch.ones(2, dtype=torch.float64), atol=1e-6
    )
    assert torch.allclose(
        ncc(0.2 * img - 4.0, img, window=window), torch.ones(2, dtype=torch.float64), atol=1e-6
    )


def test_unrelated_noise_is_low(images):
    img, noise = images
    assert ncc(img, noise).abs().max() < 0.05
    # local squared correlation of independent windows of n = 9*9*3 samples: E ~ 1/(n-1)
    assert ncc(img, noise, window=9).max() < 0.05


def test_global_matches_pearson_and_sign():
    a = torch.tensor([1.0, 2.0, 3.0, 4.0, 0.5, 7.0], dtype=torch.float64).view(1, 1, 2, 3)
    b = torch.tensor([1.0, 3.0, 2.0, 5.0, 1.0, 4.0], dtype=torch.float64).view(1, 1, 2, 3)
    ref = np.corrcoef(a.flatten().numpy(), b.flatten().numpy())[0, 1]
    assert ncc(a, b).item() == pytest.approx(ref, abs=1e-9)
    assert ncc(a, -a).item() == pytest.approx(-1.0, abs=1e-9)
    # the local (squared) form does not see the sign
    assert ncc(a, -a, window=3).item() == pytest.approx(1.0, abs=1e-6)


def test_mask_restricts_to_valid_pixels(images):
    img, noise = images
    g = torch.Generator().manual_seed(1)
    mask = torch.rand(2, 1, 32, 96, generator=g) > 0.3
    other = torch.where(mask, 3.0 * img + 1.0, noise * 100.0)  # garbage outside the mask
    assert torch.allclose(ncc(img, other, mask=mask), torch.ones(2, dtype=torch.float64), atol=1e-6)
    m = mask[0, 0].numpy()
    ref = np.corrcoef(img[0].numpy()[:, m].ravel(), noise[0].numpy()[:, m].ravel())[0, 1]
    assert ncc(img, noise, mask=mask)[0].item() == pytest.approx(ref, abs=1e-9)


def test_whole_image_window_equals_squared_global(images):
    img, noise = images
    a, b = img[:, :, :8, :10], (0.5 * img + noise)[:, :, :8, :10]
    local = ncc(a, b, window=19, eps=0.0)  # every pixel's window covers the whole image
    assert torch.allclose(local, ncc(a, b, eps=0.0) ** 2, atol=1e-9)


def test_bad_input_raises(images):
    img, _ = images
    with pytest.raises(ValueError, match="window"):
        ncc(img, img, window=4)
    with pytest.raises(ValueError, match="mask"):
        ncc(img, img, mask=torch.ones(2, 1, 5, 5))


def _local_ncc_by_loops(a: np.ndarray, b: np.ndarray, window: int, signed: bool) -> float:
    """Eq. 13 written out: per pixel, the correlation over its window (the samples inside
    the image, all channels) with local means; squared unless ``signed``; mean over pixels."""
    _, h, w = a.shape
    r = window // 2
    values = []
    for y in range(h):
        for x in range(w):
            sa = a[:, max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].ravel()
            sb = b[:, max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1].ravel()
            da, db = sa - sa.mean(), sb - sb.mean()
            cross, var = (da * db).sum(), (da * da).sum() * (db * db).sum()
            values.append(cross / np.sqrt(var) if signed else cross**2 / var)
    return float(np.mean(values))


@pytest.mark.parametrize("form", ["squared", "signed"])
def test_local_forms_equal_eq13_written_out(images, form):
    img, noise = images
    a, b = img[:1, :, :6, :7], (0.4 * img - 0.8 * noise)[:1, :, :6, :7]
    ref = _local_ncc_by_loops(a[0].numpy(), b[0].numpy(), 3, signed=form == "signed")
    assert ncc(a, b, window=3, form=form, eps=0.0).item() == pytest.approx(ref, abs=1e-10)
    if form == "squared":  # the default with a window is eq. 13's squared form
        assert ncc(a, b, window=3, eps=0.0).item() == pytest.approx(ref, abs=1e-10)


def test_signed_local_form_sees_the_sign(images):
    img, _ = images
    ones = torch.ones(2, dtype=torch.float64)
    assert torch.allclose(ncc(img, -img, window=9), ones, atol=1e-6)  # squared: sign-invariant
    assert torch.allclose(ncc(img, -img, window=9, form="signed"), -ones, atol=1e-6)
    assert torch.allclose(ncc(img, 3.0 * img + 1.0, window=9, form="signed"), ones, atol=1e-6)
    # the global coefficient is signed by default; its squared form is r^2
    r = ncc(img, 0.5 * img + torch.flip(img, dims=[-1]))
    assert torch.allclose(ncc(img, 0.5 * img + torch.flip(img, dims=[-1]), form="squared"), r * r)
    with pytest.raises(ValueError, match="form"):
        ncc(img, img, window=9, form="absolute")
