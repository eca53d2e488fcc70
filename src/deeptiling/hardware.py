"""Device and precision: use what the hardware has and fall back cleanly where it lacks it."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

from .encoder import Encoder
from .errors import DeeptilingError


@dataclass(frozen=True)
class Compute:
    """Where and in which precision the network runs."""

    device: torch.device
    # dtype the network runs in during synthesis (bf16), or None for plain fp32.
    autocast: torch.dtype | None
    # channels_last memory format, which oneDNN (CPU) and cuDNN run faster with bf16.
    channels_last: bool

    def working(self, encoder: Encoder) -> Encoder:
        """`encoder` (on this device) as synthesis runs it: a bf16 copy where bf16 is used, else itself.

        The same numbers as autocast, whose convolutions run in bf16 too, without casting every weight again
        on every evaluation (a fifth of an evaluation's time here). Gram matrices and losses stay fp32.
        """
        if self.autocast is None:
            return encoder
        memory_format = torch.channels_last if self.channels_last else torch.contiguous_format
        return copy.deepcopy(encoder).to(dtype=self.autocast, memory_format=memory_format)

    def describe(self) -> str:
        return f"{self.device} {'bf16' if self.autocast else 'fp32'}"


def available_memory(device: torch.device) -> int | None:
    """Bytes a job can still allocate on `device`: the GPU's free memory, or the system's MemAvailable for the
    CPU; None where it cannot be told."""
    if device.type == "cuda":
        return torch.cuda.mem_get_info(device)[0]
    if device.type != "cpu":
        return None
    try:
        with open("/proc/meminfo") as f:
            fields = dict(line.split(":", 1) for line in f)
        return int(fields["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        return None


def cpu_has_bf16() -> bool:
    """True where the CPU computes bf16 natively (AVX512-BF16 or AMX); elsewhere bf16 is emulated and slow."""
    checks = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    return any(getattr(torch.cpu, name, lambda: False)() for name in checks)


def pick_device(name: str) -> torch.device:
    """"auto" picks cuda, then mps, then cpu; a named device must be present."""
    if name == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        if torch.backends.mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    kind = name.split(":")[0]
    present = {"cpu": True, "cuda": torch.cuda.is_available(), "mps": torch.backends.mps.is_available()}[kind]
    if not present:
        raise DeeptilingError(f"device: got {name!r}, but this PyTorch build sees no {kind} device; "
                              "use --device auto or cpu")
    return torch.device(name)


def resolve(device: str, precision: str) -> Compute:
    """Turn the user's device and precision choices ("auto" included) into a Compute."""
    dev = pick_device(device)
    if precision == "auto":
        if dev.type == "cuda":
            # Without this flag PyTorch counts GPUs that only emulate bf16 (pre-Ampere), where it is slow.
            bf16 = torch.cuda.is_bf16_supported(including_emulation=False)
        else:
            bf16 = dev.type == "cpu" and cpu_has_bf16()
    else:
        bf16 = precision == "bf16"
    if bf16 and dev.type == "mps":
        raise DeeptilingError("precision: bf16 autocast is not supported on mps; use --precision fp32 or auto")
    return Compute(dev, torch.bfloat16 if bf16 else None, channels_last=bf16)
