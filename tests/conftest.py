"""Shared fixtures: tiny random encoders and small textures the tests make themselves."""

from __future__ import annotations

import dataclasses
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch

from deeptiling.config import Options
from deeptiling.encoder import Encoder, random_weights

# Small, fast and deterministic: full resolution only, fp32, few iterations.
TINY = Options(scales=(1,), iterations=(5,), device="cpu", precision="fp32")
# The same with a coarse stage, which a grow's guide needs (`GrowSpec.guide`).
GUIDED = dataclasses.replace(TINY, scales=(2, 1), iterations=(2, 2))
# The CLI's flags for the same kind of run, quiet (with a tiny encoder's --weights).
QUICK_CLI = ["--scales", "1", "--iterations", "2", "--precision", "fp32", "--device", "cpu", "-q"]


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


def interruptible(command: list[str], **popen) -> subprocess.Popen:
    """Start `command` as a terminal starts a foreground job, with Ctrl-C (SIGINT) at its default.

    A shell starts background jobs with SIGINT ignored, and children inherit an ignored signal: a test run
    started that way (CI in the background, say) would start a CLI on which SIGINT does nothing. A signal with
    a handler is reset to its default in the child, so SIGINT has one while the child starts."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return subprocess.Popen(command, **popen)
    finally:
        signal.signal(signal.SIGINT, previous)


def material_maps(size: int = 48, seed: int = 0) -> dict[str, np.ndarray]:
    """A small material, each map derived from one height field: the height (16-bit grey), its normal map
    (8-bit RGB, OpenGL), an albedo that is a colour ramp of the height (8-bit RGB) and a roughness that is its
    inverse (8-bit grey)."""
    import torch

    from deeptiling.material import encode_normals, normals_from_height

    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:size, 0:size]
    height = 0.5 + 0.25 * np.sin(x / 2.5) * np.cos(y / 3.5) + 0.1 * rng.standard_normal((size, size))
    height = np.clip(height, 0, 1).astype(np.float32)
    normal = encode_normals(normals_from_height(torch.from_numpy(height), 8.0)).permute(1, 2, 0).numpy()
    albedo = np.stack([0.3 + 0.6 * height, 0.2 + 0.3 * height, 0.1 + 0.1 * height], axis=-1)
    return {"height": np.rint(height * 65535).astype(np.uint16),
            "normal": np.rint(normal * 255).astype(np.uint8),
            "color": np.rint(albedo * 255).astype(np.uint8),
            "roughness": np.rint((1 - height) * 255).astype(np.uint8)}


def record_schedules(monkeypatch, field: str) -> list:
    """Replace the optimization with a recorder of one field of the schedule it is given (returning the canvas
    as it is); returns the list it appends to."""
    seen = []

    def record(layout, targets, network, compute, schedule, *rest):
        seen.append(getattr(schedule, field))
        return layout.canvas

    monkeypatch.setattr("deeptiling.session.synthesize", record)
    return seen


def imported_by_an_extend(module: str) -> bool:
    """Whether a fresh process that imports the CLI and runs a tiny extend (a random encoder, no weights) has
    imported `module`: for the imports that cost every process time and only some jobs need."""
    code = ("import sys, torch\n"
            "import deeptiling.cli\n"
            "from deeptiling.config import Options\n"
            "from deeptiling.encoder import Encoder, random_weights\n"
            "from deeptiling.session import Session\n"
            "image = (torch.rand(40, 40, 3) * 255).to(torch.uint8).numpy()\n"
            "Session(image, Options(scales=(1,), iterations=(3,), device='cpu', precision='fp32'),\n"
            "        encoder=Encoder(random_weights(seed=0))).extend()\n"
            f"print({module!r} in sys.modules)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return done.stdout.strip() == "True"
