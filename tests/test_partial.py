"""The partial forward (`Encoder.around`): each layer recomputed only where the changed pixels reach, exactly."""

import pytest
import torch

from deeptiling.encoder import Encoder, random_weights, reach_boxes

LAYERS = ("relu1_1", "pool1", "pool2", "pool3", "pool4")


def test_reach_boxes_grow_by_a_position_per_convolution_and_halve_at_a_pooling():
    names = ("conv1_1", "relu1_1", "conv1_2", "relu1_2", "pool1", "conv2_1")
    boxes = reach_boxes(names, (4, 6, 5, 9), (10, 11))
    assert boxes == {"conv1_1": (3, 7, 4, 10), "relu1_1": (3, 7, 4, 10), "conv1_2": (2, 8, 3, 11),
                     "relu1_2": (2, 8, 3, 11), "pool1": (1, 4, 1, 5), "conv2_1": (0, 5, 0, 5)}


@pytest.mark.parametrize("size, box", [
    ((40, 56), (5, 23, 30, 50)),  # inside: slabs on all four sides
    ((37, 61), (0, 37, 33, 61)),  # an extend to the right, odd sizes: the poolings drop a row and a column
    ((33, 35), (0, 33, 0, 10)),  # at the left edge: reflect padding there
    ((48, 96), (0, 48, 48, 96)),
])
def test_the_partial_forward_is_the_whole_forward_at_its_boxes_and_so_is_its_gradient(size, box):
    encoder = Encoder(random_weights(seed=1)).double()
    generator = torch.Generator().manual_seed(0)
    image = torch.rand(1, 3, *size, generator=generator, dtype=torch.float64)
    partial, before = encoder.around(image, box, LAYERS)
    assert all(torch.equal(before[k], v) for k, v in encoder(image, LAYERS).items())
    y0, y1, x0, x1 = box
    changed = image.clone()
    changed[:, :, y0:y1, x0:x1] = torch.rand(1, 3, y1 - y0, x1 - x0, generator=generator, dtype=torch.float64)
    pixels = changed[:, :, y0:y1, x0:x1].clone().requires_grad_(True)
    got = partial(pixels)
    whole = changed.clone().requires_grad_(True)
    expected = encoder(whole, LAYERS)
    weights = {k: torch.randn(v.shape, generator=generator, dtype=torch.float64) for k, v in expected.items()}
    for layer in LAYERS:
        b0, b1, c0, c1 = partial.boxes[layer]
        assert torch.allclose(got[layer], expected[layer][:, :, b0:b1, c0:c1], rtol=0, atol=1e-12)
        outside = torch.ones(expected[layer].shape, dtype=torch.bool)
        outside[:, :, b0:b1, c0:c1] = False  # beyond its box a layer is the original image's
        assert torch.allclose(expected[layer][outside], before[layer][outside], rtol=0, atol=1e-12)
    (mine,) = torch.autograd.grad(sum((got[k] * weights[k][:, :, b[0]:b[1], b[2]:b[3]]).sum()
                                      for k, b in ((k, partial.boxes[k]) for k in LAYERS)), pixels)
    (theirs,) = torch.autograd.grad(sum((expected[k] * weights[k]).sum() for k in LAYERS), whole)
    assert torch.allclose(mine, theirs[:, :, y0:y1, x0:x1], rtol=0, atol=1e-12)


def test_a_material_s_maps_each_go_through_the_partial_forward():
    encoder = Encoder(random_weights(seed=2)).double()
    image = torch.rand(1, 6, 40, 48, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    partial, _ = encoder.around(image, (0, 40, 24, 48), LAYERS)
    got = partial(image[:, :, :, 24:])
    for layer, features in encoder(image, LAYERS).items():
        b0, b1, c0, c1 = partial.boxes[layer]
        assert torch.allclose(got[layer], features[:, :, b0:b1, c0:c1], rtol=0, atol=1e-12)
