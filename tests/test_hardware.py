"""Device and precision: the bf16 working copy of the encoder computes what autocast computes, and runs in
the layout it is fastest in."""

import torch

from deeptiling.encoder import Encoder, random_weights
from deeptiling.hardware import Compute
from deeptiling.statistics import gram
from deeptiling.synthesis import LAYER_WEIGHTS, Layout, Objective


def test_the_bf16_working_copy_matches_autocast_and_leaves_the_fp32_encoder_alone():
    encoder = Encoder(random_weights(seed=3))
    compute = Compute(torch.device("cpu"), torch.bfloat16, channels_last=True)
    working = compute.working(encoder)
    image = torch.rand(1, 3, 32, 32).contiguous(memory_format=torch.channels_last)
    layers = ("relu1_1", "pool2", "pool4")
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = encoder(image, layers)
    with torch.no_grad():
        got = working(image, layers)
    for layer in layers:
        assert got[layer].dtype == torch.bfloat16
        assert torch.equal(got[layer], expected[layer])
    assert encoder.input.weight.dtype == torch.float32  # reported losses still run in fp32


def test_fp32_works_on_the_encoder_itself():
    encoder = Encoder(random_weights(seed=3))
    assert Compute(torch.device("cpu"), None, channels_last=False).working(encoder) is encoder


def test_the_objective_sends_the_network_channels_last_gradients(monkeypatch):
    # The network's backward runs channels_last in bf16; a loss-layer gradient in another layout is converted
    # at every layer (a third of a full-resolution evaluation here once).
    compute = Compute(torch.device("cpu"), torch.bfloat16, channels_last=True)
    working = compute.working(Encoder(random_weights(seed=3)))
    known = torch.zeros(32, 64, dtype=torch.bool)
    known[:, :32] = True
    layout = Layout(torch.rand(3, 32, 64), known, ~known)
    with torch.no_grad():
        targets = {k: gram(v[0]) for k, v in working(torch.rand(1, 3, 32, 32), tuple(LAYER_WEIGHTS)).items()}
    objective = Objective(layout, targets, working, compute, region_weight=1.0)
    seen = {}
    forward = working.forward

    def hooked(*args, **kwargs):
        out = forward(*args, **kwargs)
        for name, value in out.items():
            value.register_hook(lambda g, name=name: seen.update(
                {name: g.is_contiguous(memory_format=torch.channels_last)}))
        return out

    monkeypatch.setattr(working, "forward", hooked)
    objective(objective.values(torch.rand(3, 32, 64)).requires_grad_(True)).backward()
    assert seen == {name: True for name in LAYER_WEIGHTS}
