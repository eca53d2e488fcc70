"""What the benchmarks share: the shared textures they run on, the unit of cost, running a version of the
command and timing it, and their Markdown tables."""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SKIP = ("mask", "bricks")  # the inpainting mask, and the texture with a hole (a fill benchmark)


def textures(folder: str | Path) -> list[Path]:
    """The shared textures of `folder` an extend benchmark runs on, sorted by name."""
    return sorted(p for p in Path(folder).iterdir()
                  if p.suffix.lower() in (".png", ".jpg", ".jpeg") and not any(s in p.name for s in SKIP))


def centre_box(height: int, width: int, size: int) -> tuple[int, int, int]:
    """(top, left, side) of the centre `size` x `size` square of a `height` x `width` image (smaller if it is)."""
    side = min(size, height, width)
    return (height - side) // 2, (width - side) // 2, side


def centre_crop(path: Path, size: int):
    """The centre `size` x `size` of a texture's pixels (smaller if it is), alpha dropped."""
    import numpy as np

    import deeptiling

    pixels = deeptiling.load(path).pixels
    top, left, side = centre_box(*pixels.shape[:2], size)
    return np.ascontiguousarray(pixels[top: top + side, left: left + side, :3 if pixels.shape[2] >= 3 else 1])


def variant(text: str) -> tuple[str, list[str]]:
    """A `--variant` argument, NAME=FLAGS, as (NAME, the flags split on spaces); argparse's type for it."""
    import argparse

    name, sep, flags = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected NAME=FLAGS")
    return name, flags.split()


def table(header: list[str], rows: list[list[str]]) -> None:
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for r in rows:
        print("| " + " | ".join(r) + " |", flush=True)


def reference_seconds() -> float:
    """Median seconds of one reference evaluation (see the module docstring)."""
    import torch
    from torch import nn

    from deeptiling.hardware import cpu_has_bf16

    layers, c = [], 3
    for width, n in zip((64, 128, 256, 512), (2, 2, 4, 4)):
        for _ in range(n):
            layers += [nn.Conv2d(c, width, 3, padding=1, padding_mode="reflect"), nn.ReLU()]
            c = width
        layers.append(nn.AvgPool2d(2))
    bf16 = cpu_has_bf16()
    fmt = torch.channels_last if bf16 else torch.contiguous_format
    net = nn.Sequential(*layers).to(memory_format=fmt)
    x = torch.rand(1, 3, 256, 512).contiguous(memory_format=fmt).requires_grad_(True)

    def once() -> float:
        start = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            y = net(x)
        y.float().sum().backward()
        return time.perf_counter() - start

    once()
    return statistics.median(once() for _ in range(5))


def timed(cmd: list[str], env: dict | None = None) -> tuple[float, float]:
    """Run `cmd`; (wall seconds from process start to exit, the child's peak RSS in MB)."""
    start = time.perf_counter()
    done = subprocess.run(["/usr/bin/env", "python3", "-c", _RSS, *cmd], capture_output=True, text=True, env=env)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: {done.stderr.strip().splitlines()[-1:]}")
    return seconds, float(done.stdout.strip().splitlines()[-1])


# A tiny parent that runs the command and prints its peak RSS (ru_maxrss of the children, in MB).
_RSS = ("import resource, subprocess, sys; r = subprocess.run(sys.argv[1:]); "
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024); sys.exit(r.returncode)")


def deeptiling_cmd(src: Path, args: list[str]) -> tuple[list[str], dict]:
    # Bytecode caches are written and used, as in an installed package: where PYTHONDONTWRITEBYTECODE is set
    # (this workplace sets it), every process compiled deeptiling's modules again, about 0.2 s of each job.
    env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(src)
    # the command's own entry point, which sets up the process first; older versions had none but the CLI's
    entry = "deeptiling" if (src / "deeptiling" / "__main__.py").exists() else "deeptiling.cli"
    return [sys.executable, "-m", entry, *args], env
