"""The encoder's layers under autograd: the same features and gradients as torch's own layers, with only the
weights and one byte per ReLU output kept for the backward."""

import pytest
import torch
import torch.nn.functional as F

from deeptiling.encoder import Encoder, _positive, random_weights

LAYERS = ("relu1_1", "pool1", "pool2", "pool3", "pool4")


def torch_layers(encoder: Encoder, image: torch.Tensor, wrap: bool) -> dict[str, torch.Tensor]:
    """The encoder's forward with torch's own pad, convolution, ReLU and pooling, whose autograd keeps what it
    keeps: the reference."""
    x, features = encoder._maps(image), {}
    for name in encoder.names[: encoder.names.index("pool4") + 1]:
        if name.startswith("conv"):
            x = encoder.convs[name](F.pad(x, (1, 1, 1, 1), mode="circular" if wrap else encoder.pad_mode))
        else:
            x = F.relu(x) if name.startswith("relu") else F.avg_pool2d(x, 2)
        if name in LAYERS:
            features[name] = x
    return features


def encoder_with(padding: str) -> Encoder:
    encoder = Encoder(random_weights(seed=4)).double()
    encoder.pad_mode = padding
    return encoder


@pytest.mark.parametrize("padding, wrap", [("reflect", False), ("constant", False), ("reflect", True)])
@pytest.mark.parametrize("size", [(32, 48), (37, 45)])  # odd sides: each pooling drops a row or a column
def test_the_layers_give_torch_s_own_features_and_gradients_bit_for_bit(padding, wrap, size):
    encoder = encoder_with(padding)
    generator = torch.Generator().manual_seed(5)
    image = torch.rand(1, 3, *size, generator=generator, dtype=torch.float64)
    mine, theirs = image.clone().requires_grad_(True), image.clone().requires_grad_(True)
    got, expected = encoder(mine, LAYERS, wrap), torch_layers(encoder, theirs, wrap)
    weights = {k: torch.randn(v.shape, generator=generator, dtype=torch.float64) for k, v in expected.items()}
    assert all(torch.equal(got[k], expected[k]) for k in LAYERS)
    (a,) = torch.autograd.grad(sum((got[k] * weights[k]).sum() for k in LAYERS), mine)
    (b,) = torch.autograd.grad(sum((expected[k] * weights[k]).sum() for k in LAYERS), theirs)
    assert torch.equal(a, b)


def saved_by(run) -> list[torch.Tensor]:
    """Every tensor autograd keeps for the backward while `run()` builds its graph."""
    saved = []
    with torch.autograd.graph.saved_tensors_hooks(lambda t: saved.append(t) or t, lambda t: t):
        run()
    return saved


def test_the_backward_keeps_the_weights_and_a_byte_per_relu_output_not_the_features():
    encoder = encoder_with("reflect")
    image = torch.rand(1, 3, 40, 40, dtype=torch.float64, requires_grad=True)
    weights = {p.untyped_storage().data_ptr() for p in encoder.parameters()}
    ours = saved_by(lambda: encoder(image, LAYERS))
    partial, _ = encoder.around(image.detach(), (0, 40, 20, 40), LAYERS)
    ours += saved_by(lambda: partial(image[:, :, :, 20:].detach().requires_grad_(True)))
    # the weights, ReLU's masks and the input transform's (1x1, RGB to RGB) input: no feature map
    kept = [t for t in ours if t.untyped_storage().data_ptr() not in weights and t.dtype != torch.uint8]
    assert kept and all(t.shape[1] == 3 for t in kept)
    relus = sum(name.startswith("relu") for name in encoder.names[: encoder.names.index("pool4") + 1])
    assert sum(t.dtype == torch.uint8 for t in ours) == 2 * relus
    theirs = saved_by(lambda: torch_layers(encoder, image, False))
    assert sum(t.shape[1] > 3 for t in theirs if t.untyped_storage().data_ptr() not in weights) >= 2 * relus


def test_without_autograd_the_layers_keep_nothing():
    encoder = encoder_with("reflect")
    image = torch.rand(1, 3, 32, 32, dtype=torch.float64, requires_grad=True)
    with torch.no_grad():
        assert saved_by(lambda: encoder(image, LAYERS)) == []


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16, torch.float32, torch.float64])
def test_which_relu_outputs_are_positive_is_read_from_their_bits_as_a_comparison_would(dtype):
    values = torch.relu(torch.randn(4096, generator=torch.Generator().manual_seed(0))).to(dtype)
    values[:4] = torch.tensor([0.0, -0.0, float("inf"), torch.finfo(dtype).tiny], dtype=dtype)
    assert _positive(values)[:4].tolist() == [False, False, True, True]  # -0 reads as a negative integer
    assert torch.equal(_positive(values), values > 0)
