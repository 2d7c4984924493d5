import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from ikap_drake.planning import preprocess_depth

NAN, INF = float("nan"), float("inf")


def reference_valid_min(raw, height, width, max_depth):
    """Loop reference: min over the valid pixels of each adaptive-pool window
    (rows floor(i H / h) .. ceil((i + 1) H / h)), 0 if there are none."""
    H, W = raw.shape
    out = np.zeros((height, width))
    for i in range(height):
        for j in range(width):
            window = raw[i * H // height:math.ceil((i + 1) * H / height),
                         j * W // width:math.ceil((j + 1) * W / width)]
            valid = window[np.isfinite(window) & (window > 0) & (window <= max_depth)]
            out[i, j] = valid.min() if valid.size else 0.0
    return out


def test_invalid_pixels_become_zero_at_input_size():
    raw = torch.tensor([[[0.0, NAN, INF, 10.5], [-1.0, 3.0, 10.0, 0.2]]])
    out = preprocess_depth(raw, (2, 4), normalize=True)
    expected = torch.tensor([[[[0.0, 0.0, 0.0, 0.0], [0.0, 0.3, 1.0, 0.02]]]])
    torch.testing.assert_close(out, expected)  # normalised by max_depth = 10 m


def test_valid_min_on_hand_made_image():
    raw = torch.tensor([[[0.0, 2.0, INF, 11.0, NAN, NAN],
                         [NAN, 3.0, 5.0, 6.0, 0.0, INF]]])
    out = preprocess_depth(raw, (1, 3))
    torch.testing.assert_close(out, torch.tensor([[[[2.0, 5.0, 0.0]]]]))


@pytest.mark.parametrize("raw_size, size", [((37, 53), (9, 13)), ((40, 60), (10, 15)),
                                            ((5, 7), (9, 13))])
def test_valid_min_matches_loop_reference(raw_size, size):
    generator = torch.Generator().manual_seed(0)
    raw = torch.rand(2, *raw_size, generator=generator, dtype=torch.float64) * 14
    choice = torch.rand(raw.shape, generator=generator)
    raw[choice < 0.15] = 0.0
    raw[(choice >= 0.15) & (choice < 0.25)] = INF
    raw[(choice >= 0.25) & (choice < 0.3)] = NAN
    raw[0, : raw_size[0] // 2] = 0.0  # a large invalid block
    out = preprocess_depth(raw, size)
    for b in range(2):
        expected = reference_valid_min(raw[b].numpy(), *size, 10.0)
        np.testing.assert_allclose(out[b, 0].numpy(), expected, rtol=0, atol=0)


@pytest.mark.parametrize("resize", ["valid_min", "nearest"])
def test_resize_never_averages_invalid_zeros_into_depth(resize):
    """An edge between invalid and 4 m pixels, resized by a non-integer factor:
    only 0 and 4 may come out (area averaging would invent depths in between)."""
    raw = torch.zeros(1, 1, 50, 70)
    raw[..., 33:] = 4.0
    raw[..., ::3, :10] = INF
    out = preprocess_depth(raw, (11, 16), resize=resize)
    assert set(out.unique().tolist()) == {0.0, 4.0}
    averaged = F.interpolate(raw.nan_to_num(posinf=0.0), (11, 16), mode="area")
    assert len(set(averaged.unique().tolist()) - {0.0, 4.0}) > 0


def test_valid_min_keeps_thin_near_obstacle():
    raw = torch.full((1, 1, 360, 640), 8.0)
    raw[..., 301] = 1.5  # a pole one pixel wide
    out = preprocess_depth(raw, (90, 160))
    assert (out[..., 75] == 1.5).all() and (out[..., :75] == 8.0).all()
    nearest = preprocess_depth(raw, (90, 160), resize="nearest")
    assert (nearest == 8.0).all()  # the documented weakness of "nearest"


def test_channels_repeat_and_dtype_follows_input():
    raw = torch.rand(3, 1, 8, 12, dtype=torch.float64) * 5 + 0.1
    out = preprocess_depth(raw, (8, 12), channels=3)
    assert out.shape == (3, 3, 8, 12) and out.dtype == torch.float64
    for channel in range(3):
        torch.testing.assert_close(out[:, channel], raw[:, 0])


@pytest.mark.parametrize("bad, message", [
    (torch.zeros(8, 12), r"\(B, 1, H, W\) or \(B, H, W\)"),
    (torch.zeros(1, 2, 8, 12), r"got \(1, 2, 8, 12\)"),
    (torch.zeros(1, 0, 12), "H >= 1 and W >= 1"),
    (torch.zeros(1, 8, 12, dtype=torch.int32), "floating-point"),
    (np.zeros((1, 8, 12), dtype=np.float32), "torch.Tensor"),
])
def test_bad_depth_raises_clear_error(bad, message):
    with pytest.raises(ValueError, match=message):
        preprocess_depth(bad, (8, 12))


@pytest.mark.parametrize("resize", ["valid_min", "nearest"])
def test_an_empty_batch_gives_an_empty_input(resize):
    out = preprocess_depth(torch.zeros(0, 1, 16, 30), (8, 12), resize=resize, channels=3)
    assert out.shape == (0, 3, 8, 12)


def test_unknown_resize_mode_raises():
    with pytest.raises(ValueError, match="valid_min"):
        preprocess_depth(torch.ones(1, 8, 12), (4, 6), resize="bilinear")
