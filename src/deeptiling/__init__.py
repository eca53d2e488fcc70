"""deeptiling: grow textures tile by tile with VGG19 Gram statistics (Toulatzis & Fudos, Deep Tiling).

The names below are imported on first use (PEP 562), not with the package: so that `deeptiling.__main__`, the
command's entry point, can set up the process before anything imports torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

# Each public name and the module it comes from.
_EXPORTS = {
    "config": ("PRESETS", "ExtendSpec", "FillSpec", "GrowSpec", "Options", "Schedule"),
    "errors": ("Cancelled", "DeeptilingError"),
    "events": ("StageStarted", "Step", "TileFinished", "TileStarted"),
    "session": ("Extension", "Session", "Tiled", "extend"),
    "formats": ("save",),
    "texture": ("Texture", "example", "from_array", "load"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)

if TYPE_CHECKING:
    from .config import PRESETS, ExtendSpec, FillSpec, GrowSpec, Options, Schedule
    from .errors import Cancelled, DeeptilingError
    from .events import StageStarted, Step, TileFinished, TileStarted
    from .formats import save
    from .session import Extension, Session, Tiled, extend
    from .texture import Texture, example, from_array, load


def __getattr__(name: str):
    """A public name, or a submodule not yet imported (`deeptiling.metrics`), imported now."""
    if name in _MODULE_OF:
        return getattr(importlib.import_module(f".{_MODULE_OF[name]}", __name__), name)
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as missing:
        if missing.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
