"""deeptiling: grow textures tile by tile with VGG19 Gram statistics (Toulatzis & Fudos, Deep Tiling)."""

from .config import PRESETS, ExtendSpec, Options, Schedule
from .errors import DeeptilingError
from .events import StageStarted, Step, TileFinished, TileStarted
from .session import Extension, Session, extend
from .texture import Texture, from_array, load, save

__all__ = ["PRESETS", "DeeptilingError", "ExtendSpec", "Extension", "Options", "Schedule", "Session",
           "StageStarted", "Step", "Texture", "TileFinished", "TileStarted", "extend", "from_array", "load",
           "save"]
