"""Shared fixtures: tiny random encoders and small textures the tests make themselves."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deeptiling.config import Options
from deeptiling.encoder import Encoder, random_weights

# Small, fast and deterministic: full resolution only, fp32, few iterations.
TINY = Options(scales=(1,), iterations=(5,), device="cpu", precision="fp32")


@pytest.fixture
def encoder() -> Encoder:
    return Encoder(random_weights(seed=0))


def stripes(height: int = 48, width: int = 48, seed: int = 0) -> np.ndarray:
    """A colour texture: diagonal stripes with noise, uint8 RGB."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:height, 0:width]
    base = 0.5 + 0.4 * np.sin((x + y) / 3.0)
    image = np.stack([base, 1 - base, 0.5 * base], axis=-1) + 0.1 * rng.standard_normal((height, width, 3))
    return (np.clip(image, 0, 1) * 255).astype(np.uint8)


@pytest.fixture
def texture() -> np.ndarray:
    return stripes()


def save_tiny_weights(path) -> str:
    """Tiny random weights written as a normalized-VGG Sequential state dict; returns the path."""
    w = random_weights(seed=0)
    state = {"0.weight": w.input_weight, "0.bias": w.input_bias}
    for i, (cw, cb) in enumerate(w.convs):
        state[f"{2 + 3 * i}.weight"] = cw
        state[f"{2 + 3 * i}.bias"] = cb
    torch.save(state, path)
    return str(path)


@pytest.fixture
def tiny_weights(tmp_path) -> str:
    return save_tiny_weights(tmp_path / "tiny.pth")
