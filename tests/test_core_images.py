"""The one image → tensor converter and the one antialiased resize (depthstream.core.images).

Each test replays the arithmetic the former copies wrote (``torch.from_numpy(a).permute(2, 0, 1)
.float() / 255`` and ``F.interpolate(bilinear, align_corners=False, antialias=True)``) and
demands bit-equality, and checks that every former call site now gives exactly that.
"""

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from PIL import Image

from depthstream.core.images import image_to_tensor, resize_antialiased, rgb_array

RNG = np.random.default_rng(0)
RGB = RNG.integers(0, 256, size=(9, 13, 3), dtype=np.uint8)


def _reference(array: np.ndarray, dtype=torch.float32) -> torch.Tensor:
    """The former copies' arithmetic: HWC uint8 → CHW, cast, then / 255."""
    return torch.from_numpy(np.ascontiguousarray(array)).permute(2, 0, 1).to(dtype) / 255.0


def _bilinear_aa(x: torch.Tensor, size) -> torch.Tensor:
    return F.interpolate(x, size=size, mode="bilinear", align_corners=False, antialias=True)


def test_uint8_sources_are_divided_by_255_bit_exactly():
    expected = _reference(RGB)
    for source in (RGB, Image.fromarray(RGB), torch.from_numpy(RGB).permute(2, 0, 1)):
        got = image_to_tensor(source)
        assert got.dtype == torch.float32 and got.shape == (3, 9, 13)
        assert torch.equal(got, expected)
    assert torch.equal(image_to_tensor(RGB, torch.float64), _reference(RGB, torch.float64))
    # a float64 cast of the float32 result would differ in the low bits: the cast comes first
    assert not torch.equal(image_to_tensor(RGB, torch.float64), _reference(RGB).double())


def test_float_images_are_only_cast_and_never_alias_the_input():
    image = RGB.astype(np.float32) / 255.0
    got = image_to_tensor(image)
    assert torch.equal(got, torch.from_numpy(image).permute(2, 0, 1))
    image[...] = 0.0
    assert got.abs().sum() > 0  # the caller's array is not shared
    t = torch.rand(3, 4, 5)
    out = image_to_tensor(t)
    assert torch.equal(out, t) and out.data_ptr() != t.data_ptr()


@pytest.mark.parametrize(
    ("bad", "match"),
    [(np.zeros((4, 5), np.uint8), r"\(H, W, 3\)"), (torch.zeros(1, 3, 4, 5), r"\(3, H, W\)"), ([1, 2], "list")],
)
def test_other_shapes_and_types_are_refused_with_one_sentence(bad, match):
    with pytest.raises(ValueError, match=match):
        image_to_tensor(bad)


def test_rgb_array_repeats_grey_and_drops_alpha():
    grey = RGB[..., 0]
    np.testing.assert_array_equal(rgb_array(grey), np.repeat(grey[..., None], 3, axis=2))
    rgba = np.concatenate([RGB, np.full_like(RGB[..., :1], 7)], axis=2)
    np.testing.assert_array_equal(rgb_array(rgba), RGB)
    np.testing.assert_array_equal(rgb_array(Image.fromarray(rgba)), RGB)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        rgb_array(np.zeros((4, 5, 2)))


def test_resize_is_bilinear_antialiased_and_a_no_op_at_its_size():
    x = _reference(RGB)[None]
    assert resize_antialiased(x, (9, 13)) is x
    for size in ((4, 6), (18, 26)):
        assert torch.equal(resize_antialiased(x, size), _bilinear_aa(x, size))
        assert torch.equal(resize_antialiased(x, size, clamp=True), _bilinear_aa(x, size).clamp(0, 1))
    over = torch.full((1, 3, 8, 8), 1.5)
    assert resize_antialiased(over, (4, 4), clamp=True).max() == 1.0


def test_every_former_converter_is_the_one_converter():
    from depthstream.data.sequences import resize_image as dataset_image
    from depthstream.evaluation.endoscopy import _image_tensor
    from depthstream.inference.predictor import to_tensor_image
    from depthstream.inference.streaming import frame_to_tensor

    expected = _reference(RGB)
    assert torch.equal(to_tensor_image(RGB), expected[None])
    assert torch.equal(to_tensor_image(Image.fromarray(RGB)), expected[None])
    assert torch.equal(to_tensor_image(RGB[..., 0])[0, 1], _reference(RGB[..., :1])[0])  # grey → RGB
    assert torch.equal(frame_to_tensor(RGB), expected)
    assert torch.equal(dataset_image(RGB, 9, 13), expected)
    assert torch.equal(_image_tensor(RGB), _reference(RGB, torch.float64)[None])
    # a uint8 tensor is scaled like a uint8 array (the predictor used to pass 0..255 through)
    assert torch.equal(to_tensor_image(torch.from_numpy(RGB).permute(2, 0, 1)), expected[None])


def test_every_former_resize_is_the_one_resize():
    from depthstream.data.sequences import resize_image as dataset_image
    from depthstream.inference.predictor import resize_to_network
    from depthstream.losses.monocular import resize_image as pyramid_image
    from depthstream.losses.smoothness import edge_aware_smoothness
    from depthstream.losses.supervised import supervised_depth_loss

    x = _reference(RGB)[None]
    expected = _bilinear_aa(x, (4, 6))
    assert torch.equal(resize_to_network(x, (4, 6)), expected)
    assert torch.equal(pyramid_image(x, (4, 6)), expected)
    assert torch.equal(dataset_image(RGB, 4, 6), expected[0].clamp(0, 1))
    # the supervised loss' smoothness term sees the same resized image
    depth = torch.rand(1, 1, 4, 6) + 1.0
    out = supervised_depth_loss([depth], torch.rand(1, 1, 4, 6) + 1.0, x, smoothness_weight=1.0)
    assert torch.equal(out["smoothness_loss"], edge_aware_smoothness(1.0 / depth, expected))
