"""Device and precision: the bf16 working copy of the encoder computes what autocast computes, and runs in
the layout it is fastest in."""

import numpy as np
import pytest
import torch

from deeptiling import hardware
from deeptiling.config import Options
from deeptiling.encoder import Encoder, Partial, random_weights
from deeptiling.errors import DeeptilingError
from deeptiling.hardware import Compute, resolve
from deeptiling.session import Session
from deeptiling.statistics import gram, gram_loss
from deeptiling.synthesis import LAYER_WEIGHTS, Layout, Objective
from deeptiling.texture import from_array


def test_the_bf16_working_copy_matches_autocast_and_leaves_the_fp32_encoder_alone():
    encoder = Encoder(random_weights(seed=3))
    compute = Compute(torch.device("cpu"), torch.bfloat16, channels_last=True)
    working = compute.working(encoder)
    image = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(0))
    image = image.contiguous(memory_format=torch.channels_last)
    layers = ("relu1_1", "pool2", "pool4")
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        expected = encoder(image, layers)
    with torch.no_grad():
        got = working(image, layers)
    for layer in layers:
        assert got[layer].dtype == torch.bfloat16
        if hardware.cpu_has_bf16():
            assert torch.equal(got[layer], expected[layer])
        else:
            # Where bf16 is emulated (AVX2), oneDNN's kernels for the stored bf16 weights and for autocast's
            # converted ones round differently now and then: over 600 random images, 17 differed, by at most
            # 1.1% of the layer's largest value (one rounding of a convolution, carried through the network).
            difference = (got[layer].float() - expected[layer].float()).abs().max()
            assert difference <= 2 ** -6 * expected[layer].float().abs().max()
    assert encoder.input.weight.dtype == torch.float32  # the caller's encoder is left as it was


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
    assert objective.partial is not None  # the new half and what it reaches: `Encoder.around`
    seen = {}
    forward = Partial.__call__

    def hooked(*args, **kwargs):
        out = forward(*args, **kwargs)
        for name, value in out.items():
            value.register_hook(lambda g, name=name: seen.update(
                {name: g.is_contiguous(memory_format=torch.channels_last)}))
        return out

    monkeypatch.setattr(Partial, "__call__", hooked)
    objective(objective.values(torch.rand(3, 32, 64)).requires_grad_(True)).backward()
    assert seen == {name: True for name in LAYER_WEIGHTS}


def fake_cuda(monkeypatch, present: bool, native_bf16: bool):
    """A machine with (or without) a CUDA GPU whose bf16 is native or only emulated."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: present)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported",
                        lambda including_emulation=True: native_bf16 or including_emulation)


def test_auto_picks_the_gpu_and_its_native_bf16(monkeypatch):
    fake_cuda(monkeypatch, present=True, native_bf16=True)
    compute = resolve("auto", "auto")
    assert compute.device.type == "cuda" and compute.autocast == torch.bfloat16 and compute.channels_last


def test_auto_uses_fp32_on_a_gpu_that_only_emulates_bf16(monkeypatch):
    fake_cuda(monkeypatch, present=True, native_bf16=False)
    compute = resolve("auto", "auto")
    assert compute.device.type == "cuda" and compute.autocast is None and not compute.channels_last
    assert resolve("auto", "bf16").autocast == torch.bfloat16  # asked for by name, it is used


def test_auto_on_a_cpu_follows_its_bf16(monkeypatch):
    fake_cuda(monkeypatch, present=False, native_bf16=False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    for native in (True, False):
        monkeypatch.setattr(hardware, "cpu_has_bf16", lambda native=native: native)
        compute = resolve("auto", "auto")
        assert compute.device.type == "cpu" and (compute.autocast == torch.bfloat16) == native


def test_a_missing_device_is_named(monkeypatch):
    fake_cuda(monkeypatch, present=False, native_bf16=False)
    with pytest.raises(DeeptilingError, match=r"device: got 'cuda', but this PyTorch build sees no cuda device"):
        resolve("cuda", "auto")


def test_a_bf16_session_keeps_one_network_and_scores_with_it():
    # The bf16 working copy is the session's only network: no fp32 copy is held for the reported losses (42 MB
    # of the real one), and the loss is eq. (2) of that network's features, its Gram matrices in fp32.
    given = Encoder(random_weights(seed=3))
    rng = np.random.default_rng(0)
    session = Session(from_array(rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)),
                      Options(device="cpu", precision="bf16"), encoder=given)
    networks = [v for v in vars(session).values() if isinstance(v, torch.nn.Module)]
    assert networks == [session.encoder] and session.encoder is not given
    assert {p.dtype for p in session.encoder.parameters()} == {torch.bfloat16}
    assert given.input.weight.dtype == torch.float32
    image = torch.from_numpy(rng.random((3, 32, 48), dtype=np.float32))
    with torch.no_grad():
        features = session.encoder(image[None], tuple(LAYER_WEIGHTS))
        expected = gram_loss({k: gram(v[0]) for k, v in features.items()}, session.targets(1), LAYER_WEIGHTS)
    assert session.loss(image) == pytest.approx(float(expected), rel=1e-6)
    assert all(t.dtype == torch.float32 for t in session.targets(1).values())
