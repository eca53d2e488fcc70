"""Device and precision: the bf16 working copy of the encoder computes what autocast computes."""

import torch

from deeptiling.encoder import Encoder, random_weights
from deeptiling.hardware import Compute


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
