"""A session holds the network and an exemplar's statistics, so repeated jobs on one texture reuse them."""

from __future__ import annotations

import dataclasses
import itertools
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from . import plan, runner, store
from .config import (ANCHORS, FILL_TILE, ONE_WINDOW, ExtendSpec, FillSpec, GrowSpec, Options, Schedule, TileableSpec,
                     WangSpec)
from .encoder import Encoder
from .errors import DeeptilingError, invalid
from .events import Callback, TileFinished, TileStarted, ignore
from .hardware import available_memory, resolve
from .initialization import paper_alpha
from .layouts import Box, Placement, extend_layout, tileable_layout
from .statistics import (dither_energy, feature_rows, gram, gram_loss, histogram_directions, layer_position_weights,
                         reached, shifted_gram, whole_blocks)
from .metrics import centre_crop
from .spectrum import SPECTRUM_WEIGHT, lattice, modulus, regular_weight, spectrum_view
from .synthesis import (LAYER_WEIGHTS, REGION_FADE, SHIFT_LAYERS, DitherTerm, HistogramTerm, Layout, ShiftTerm,
                        SpectrumTerm, covered, downsample, shift_masks, stage_layers, synthesize,
                        synthesized_box)
from .material import Map, Material, as_material
from .texture import Texture
from .wang import BORDER, STRIP_DEPTH, WangSet, complete_set, corner_blocks
from .weights import load_weights

# Pixels of the guide beyond a guided tile synthesized with it and thrown away (`Windows`).
GUIDE_OVERLAP = 16
# The histogram weight of a grow made as one window, times the preset's (`Session.synthesize`, `whole`).
WHOLE_HISTOGRAM = 4.0
# Peak bytes per value the network outputs up to pool4, forward and backward, with the Gram rows and the
# optimizer: measured 16 (128x256 canvas) and 11 (256x512) on the CPU in bf16; the larger is kept. Measured
# before the layers' backwards kept only the weights and the ReLU masks (`encoder._Conv`), so now an upper bound.
MEMORY_PER_VALUE = 16


@dataclass(frozen=True)
class Extension:
    """The result of `Session.extend`."""

    pixels: np.ndarray  # (H, W, C) in the exemplar's pixel format; the original's pixels bit-exact
    rgb: Tensor  # (3K, H, W) float RGB of the merged image (K maps of a material, in turn)
    original: Box  # where the original sits, (x, y, width, height)
    tile: Box  # where the new tile sits
    synthesized: np.ndarray  # (H, W) bool: the pixels that were synthesized
    loss: float  # eq. (2) of the merged image against the original (`Session.loss`)
    tile_loss: float  # eq. (2) of the tile alone against the original
    seconds: float
    maps: tuple[np.ndarray, ...] = ()  # every map's pixels, for a material (`pixels` is the first)


@dataclass(frozen=True)
class Tiled:
    """The result of `Session.grow` and `Session.fill`."""

    pixels: np.ndarray | store.Canvas  # (H, W, C) in the input's pixel format (a material's maps stacked, see
    # `Material`); with a store given, its canvas (array-like: `np.asarray` reads it, `rows` streams it)
    tiles: tuple[Box, ...]  # in the order they were synthesized
    exemplar: Box | None  # where the exemplar sits in the output (grow), else None
    seconds: float
    complete: bool = True  # False when stopped by `max_tiles`; resume to go on


class Session:
    """The encoder, the exemplar and its Gram targets per scale."""

    def __init__(self, exemplar: Material | Map | Texture | np.ndarray, options: Options = Options(),
                 encoder: Encoder | None = None, known: np.ndarray | None = None):
        """`exemplar` is a texture, or a material whose maps are synthesized together. `known` (H, W) bool
        restricts the exemplar to those pixels (fill learns from an image's known part)."""
        self.material = as_material(exemplar)
        self.texture = self.material.maps[0].texture  # the first map: the size, and what evaluate compares
        self.known = None if known is None else torch.from_numpy(np.asarray(known, bool))
        if self.known is not None and tuple(self.known.shape) != (self.texture.height, self.texture.width):
            raise invalid("known", f"{self.known.shape[1]}x{self.known.shape[0]}",
                          f"the exemplar's size {self.texture.width}x{self.texture.height}")
        self.options = options
        self.schedule = options.schedule()
        self.compute = resolve(options.device, options.precision)
        self._encoder_given = encoder is not None  # else a cluster's workers load the weights themselves
        encoder = encoder if encoder is not None else Encoder(load_weights(options.weights))
        if min(self.texture.height, self.texture.width) < encoder.min_size:
            m = encoder.min_size
            raise DeeptilingError(f"image: {self.texture.width}x{self.texture.height} is too small; the network "
                                  f"needs at least {m}x{m} pixels (pool4 must keep 2x2 positions)")
        # The network as synthesis runs it (`Compute.working`: a bf16 copy where bf16 is used), and the only
        # one kept: the losses reported and `evaluate` use it too. An fp32 copy for them held 42 MB through
        # every synthesis and cost an extend about 2 evaluations (docs/benchmarks.md, "The partial forward
        # and one network").
        memory_format = torch.channels_last if self.compute.channels_last else torch.contiguous_format
        self.encoder = self.compute.working(encoder.to(self.compute.device, memory_format=memory_format))
        if self.known is not None and not self._has_deepest_cell(self.known):
            s = self.encoder.stride("pool4")
            raise DeeptilingError(f"exemplar: too little known texture; it needs at least one fully known {s}x{s} "
                                  "block (pass another image with --exemplar)")
        self.exemplar = self.material.rgb()
        # The terms for regular textures, where their weights are automatic: on for regular exemplars, off for
        # stochastic ones; a fill learning from its own image has holes in its spectrum and statistics.
        grey = self.exemplar[:3].mean(0)
        regular = regular_weight(grey) if self.known is None and (
            options.spectrum_weight is None or options.shift_weight is None or options.init == "auto") else 0.0
        self.spectrum_weight = SPECTRUM_WEIGHT * regular if options.spectrum_weight is None else options.spectrum_weight
        self.shift_weight = self.schedule.shift_weight * regular if options.shift_weight is None else \
            options.shift_weight
        # The period init's lattice (`spectrum.lattice`): asked for, or automatic for a regular exemplar.
        period = options.init == "period" or (options.init == "auto" and self.schedule.period_init and regular > 0)
        self.lattice = lattice(grey, self.known) if period else None
        if options.init == "period" and self.lattice is None:
            raise invalid("init", "period", "an exemplar that repeats along two directions: no period lattice "
                                            "was found in this one (use auto or seam)")
        self._targets: dict[int, dict[str, Tensor]] = {}
        self._shift_targets: dict[int, dict] = {}
        self._histograms: dict[int, tuple[Tensor, Tensor]] = {}  # scale -> (directions, sorted projections)

    @property
    def init(self) -> str:
        """The init the synthesis starts from: `options.init` with auto resolved (period, seam or noise); closed
        layouts under auto take the seam init all the same (`synthesize`)."""
        return "period" if self.lattice is not None else "noise" if self.options.init == "noise" else "seam"

    def _exemplar_at(self, scale: int) -> tuple[Tensor, Tensor | None]:
        """The exemplar (3K, h, w) downsampled by `scale`, and the pixels of it known there (None: all)."""
        size = (self.texture.height // scale, self.texture.width // scale)
        return downsample(self.exemplar, size), None if self.known is None else covered(self.known, size)

    def targets(self, scale: int) -> dict[str, Tensor]:
        """The exemplar's Gram matrices (fp32) at downsampling factor `scale`, computed once per scale."""
        if scale not in self._targets:
            exemplar, known = self._exemplar_at(scale)
            image = exemplar.to(self.compute.device)[None]
            with torch.no_grad():
                features = self.encoder(image, tuple(LAYER_WEIGHTS))
            self._targets[scale] = {k: gram(v[0], None if known is None else self._learnable(known, k).to(v.device))
                                    for k, v in features.items()}
        return self._targets[scale]

    def features(self, image: Tensor, layers: tuple[str, ...], wrap: bool = False) -> dict[str, Tensor]:
        """The encoder's features of `image` (3, H, W) at `layers`, each (1, C, h, w) in fp32; `wrap`: a torus."""
        with torch.no_grad():
            features = self.encoder(image.to(self.compute.device)[None].contiguous(), layers, wrap)
        return {layer: f.float() for layer, f in features.items()}

    def loss(self, image: Tensor, valid: Tensor | None = None, wrap: bool = False) -> float:
        """Eq. (2) of `image` (3, H, W) against the exemplar, over the `valid` pixels if given; `wrap`: the image
        is a torus. The network runs in the working precision, the Gram matrices and the loss in fp32."""
        if min(image.shape[1:]) < self.encoder.min_size:
            raise DeeptilingError(f"image: {image.shape[2]}x{image.shape[1]} is too small to score; the network "
                                  f"needs at least {self.encoder.min_size} pixels a side")
        grams = {}
        with torch.no_grad():  # one layer's features at a time (`Encoder.walk`)
            for layer, f in self.encoder.walk(image.to(self.compute.device)[None].contiguous(),
                                              tuple(LAYER_WEIGHTS), wrap):
                w = None if valid is None else layer_position_weights(valid, self.encoder.stride(layer)).to(f.device)
                grams[layer] = gram(f[0], w)
                del f
        return float(gram_loss(grams, self.targets(1), LAYER_WEIGHTS))

    def synthesize(self, layout: Layout, extent: int, callback: Callback = ignore, seed: int | None = None,
                   closed: bool = False, tiled: bool = False, whole: bool = False, finest: int = 1,
                   guided: int | None = None) -> Tensor:
        """Run the configured optimization on any layout; `extent` is the paper's c for the seam init.
        `seed` seeds the init's noise (default: the options' seed). `closed`: the new pixels are a large part
        of the window and surrounded by known ones (a tileable band, a Wang tile's interior); the region term
        is then off unless --region-weight sets it, the histogram term is the merged pixels' (`Objective`), and
        init auto is the seam init (the period init copied the same known edges into every Wang interior: the
        set's tiles came out alike). `tiled`: the window of a grow or fill tile, where the region term fades in
        from the known pixels (`synthesis.REGION_FADE`) and, unless `closed` (a Wang interior), the merged
        term's target is the window's (`statistics.window_target`). `whole`: the window is a whole grow
        (`grow_tile`), whose histogram weight is WHOLE_HISTOGRAM times the preset's unless --histogram-weight
        sets it. `finest` > 1: a grow's guide, the stages down to that scale alone, upsampled; `guided`: the
        canvas holds a guide made down to that scale, and the stages from that scale on start from it; the
        first synthesizes only the new pixels near the known ones (`synthesis.GUIDE_BAND`; `grow`). With
        `Schedule.edge_margin`, new pixels at the canvas's outer edge go on into a margin that is cut off
        (`Layout.with_margin`), except on a torus and in guided windows (the guide stops at the edge).

        Departure, measured (opt-in): the new pixels along a 128 px exemplar's canvas edges came out streaked
        (embark_1 grown to 384 px: 4.5% of the outer 6 px near-white against 0.5% inside and 0.7% in the crop).
        The Gram matrices are matched over the whole canvas, and its edge drew the highlights that the inside
        then lacked: the grow's gram over the new pixels 16 px or more from the edges was 17x that over all of
        them. A 16 px margin took the streaks off (1.6%) and brought the inside closer (median over eleven
        textures: gram 0.60x, swd 0.94x, lbp 0.83x), but the whole output's gram rose 9.8x, its swd 1.7x, and
        on embark_3 and embark_5 the inside's gram 2.5x (docs/benchmarks.md, "A margin beyond the canvas
        edges").

        Departure, measured: in such layouts the region term makes the new pixels beside the known ones an
        outlier line (a Wang interior of embark_1: neighbouring-column steps of 11.2 two pixels inside the
        boundary against the texture's 5.3; 3.9-6.3 without the term, and the blue box outlines around every
        Wang interior were gone). It exists for windows where the new pixels are a small part, which closed
        layouts are not.

        Departure, measured (`whole`): one histogram for all of a grow's new pixels, eight exemplars' worth for
        a 3 x 3 grow, let regions stray where others made up for them (embark_2's far corner dithered red and
        pink; swd 1.64x the tiled grow's, median of five textures). At 4x the weight: swd 0.81x (1.01x the tiled
        grow's), gram 1.00x, lbp 0.96x; embark_2's worst border 2.88 -> 1.77, but embark_5's 2.82 -> 3.70
        (docs/benchmarks.md, "One window for a grow")."""
        alpha = self.options.alpha if self.options.alpha is not None else paper_alpha(extent)
        schedule = self._stages(guided)
        if closed:
            schedule = dataclasses.replace(schedule, merged_histogram=True)
            if self.options.region_weight is None:
                schedule = dataclasses.replace(schedule, region_weight=0.0)
        if tiled:
            schedule = dataclasses.replace(schedule, region_fade=REGION_FADE, window_target=not closed)
        if whole and self.options.histogram_weight is None:
            schedule = dataclasses.replace(schedule, histogram_weight=WHOLE_HISTOGRAM * schedule.histogram_weight)
        margin = schedule.edge_margin if layout.at_edge and not layout.wrap and guided is None else 0
        try:
            rgb = synthesize(layout.with_margin(margin) if margin else layout, self.targets, self.encoder,
                             self.compute, schedule, self.options, alpha,
                             callback, self.options.seed if seed is None else seed, self._spectrum,
                             self._shift if self.shift_weight > 0 else None,
                             (lambda scale: self._histogram(scale, schedule.histogram_weight))
                             if schedule.histogram_weight > 0 else None,
                             None if closed and self.options.init == "auto" else self.lattice,
                             self._dither if schedule.dither_weight > 0 else None, finest, guided is not None)
        except (torch.OutOfMemoryError, MemoryError, RuntimeError) as e:
            if not isinstance(e, (torch.OutOfMemoryError, MemoryError)) and "alloc" not in str(e).lower():
                raise
            height, width = layout.size
            raise DeeptilingError(
                f"memory: out of memory synthesizing a {width}x{height} canvas on {self.compute.describe()}; "
                "use grow for large outputs (it works tile by tile) or pass a smaller --tile") from None
        if margin:  # cut off (`Layout.margin`)
            rgb = rgb[:, margin: rgb.shape[1] - margin, margin: rgb.shape[2] - margin]
        return self.material.constrain(rgb, layout.synth)

    def _shift(self, scale: int) -> ShiftTerm:
        """The shifted Gram term at downsampling factor `scale`: the exemplar's shifted Gram matrices there
        (`synthesis.SHIFTS` at `SHIFT_LAYERS`), computed once per scale."""
        if scale not in self._shift_targets:
            exemplar, known = self._exemplar_at(scale)
            with torch.no_grad():
                features = self.encoder(exemplar.to(self.compute.device)[None], SHIFT_LAYERS)
            valid = torch.ones(exemplar.shape[1:], dtype=torch.bool) if known is None else known
            targets = {}
            for (layer, delta), mask in shift_masks(valid, self.encoder).items():  # none for too long a shift
                rows = feature_rows(features[layer])
                targets[layer, delta] = shifted_gram(rows, mask.shape, mask.to(rows.device), delta)
            self._shift_targets[scale] = targets
        return ShiftTerm(self._shift_targets[scale], self.shift_weight)

    def _histogram(self, scale: int, weight: float) -> HistogramTerm:
        """The histogram term of `weight` at downsampling factor `scale`: the exemplar's (known) pixels there,
        projected on `histogram_directions` and sorted; computed once per scale."""
        if scale not in self._histograms:
            exemplar, known = self._exemplar_at(scale)
            pixels = exemplar.flatten(1) if known is None else exemplar.flatten(1)[:, known.flatten()]
            directions = histogram_directions(pixels.shape[0])
            self._histograms[scale] = directions, (directions @ pixels).sort(1).values
        return HistogramTerm(*self._histograms[scale], weight)

    def _dither(self, scale: int) -> DitherTerm:
        """The dither term at downsampling factor `scale`: the exemplar's (known) pixels' dither energy there."""
        exemplar, known = self._exemplar_at(scale)
        blocks = None if known is None else whole_blocks(known)
        return DitherTerm(float(dither_energy(exemplar, blocks)), self.schedule.dither_weight)

    def _spectrum(self, stage: Layout, scale: int) -> SpectrumTerm | None:
        """The spectrum term of a stage whose new pixels (its margin's left out) fill a box no larger than the
        exemplar at that scale: that box and those of its size shifted half its size towards known pixels
        (straddling a seam), where they lie wholly in valid pixels; the target is the exemplar's centre of that
        size. None where the weight is 0 or there is no such box."""
        box = synthesized_box(stage.synth & stage.inside) if self.spectrum_weight > 0 and not stage.wrap else None
        if box is None:
            return None
        y0, y1, x0, x1 = box
        h, w = y1 - y0, x1 - x0
        exemplar, _ = self._exemplar_at(scale)
        if h > exemplar.shape[1] or w > exemplar.shape[2] or min(h, w) < 8:
            return None
        height, width = stage.size
        boxes = [box]
        for dy, dx in ((0, -(w // 2)), (0, w // 2), (-(h // 2), 0), (h // 2, 0)):
            b = (y0 + dy, y1 + dy, x0 + dx, x1 + dx)
            if 0 <= b[0] and b[1] <= height and 0 <= b[2] and b[3] <= width and \
                    bool(stage.valid[b[0]:b[1], b[2]:b[3]].all()):
                boxes.append(b)
        target = modulus(spectrum_view(centre_crop(exemplar, h, w)))
        return SpectrumTerm(tuple(boxes), target, self.spectrum_weight)

    def check_memory(self, width: int, height: int, advice: str) -> None:
        """Refuse, before any work, a canvas (or a tile's window) of `width` x `height` whose synthesis would
        not fit in the device's available memory; `advice` says what to pass instead. The need is that of the
        stage that holds the most activations: each stage's size, down to the deepest layer it matches."""
        scales = self._stages().scales
        pad = 2 * self.schedule.edge_margin  # the canvas with its margin, if any
        deepest = [max(stage_layers(self.schedule, s, i > 0), key=self.encoder.names.index)
                   for i, s in enumerate(scales)]
        need = MEMORY_PER_VALUE * len(self.material.maps) * max(
            self.encoder.activations((height + pad) // s, (width + pad) // s, layer)
            for s, layer in zip(scales, deepest))
        have = available_memory(self.compute.device)
        if have is not None and need > have:
            raise DeeptilingError(f"memory: synthesizing a {width}x{height} canvas needs about {need / 1e9:.1f} GB "
                                  f"on {self.compute.device}, and {have / 1e9:.1f} GB is available; {advice}")

    def _stages(self, guided: int | None = None) -> Schedule:
        """The schedule's stages that `synthesize` runs: those the exemplar is large enough for, and with a
        guide made down to `guided`, those from that scale on."""
        stages = [(s, n) for s, n in zip(self.schedule.scales, self.schedule.iterations)
                  if self._usable(s) and (guided is None or s <= guided)]
        return dataclasses.replace(self.schedule, scales=tuple(s for s, _ in stages),
                                   iterations=tuple(n for _, n in stages))

    def _usable(self, scale: int) -> bool:
        """Whether the exemplar still has statistics at every layer when downsampled by `scale`."""
        if scale == 1:
            return True
        size = (self.texture.height // scale, self.texture.width // scale)
        if min(size) < self.encoder.min_size:
            return False
        return self.known is None or self._has_deepest_cell(covered(self.known, size))

    def _learnable(self, known: Tensor, layer: str) -> Tensor:
        """The positions of `layer` a fill learns from: those whose whole receptive field is known, so no pixel
        of the hole leaks into the exemplar's statistics; where a layer has none (holes everywhere), the
        positions whose own cell is known."""
        stride = self.encoder.stride(layer)
        clean = ~reached(~known, self.encoder.halo(layer), stride)
        return clean.float() if clean.any() else layer_position_weights(known, stride)

    def _has_deepest_cell(self, known: Tensor) -> bool:
        """Whether `known` holds a whole pool4 cell, so every layer has a statistic."""
        return bool(layer_position_weights(known, self.encoder.stride("pool4")).sum() > 0)

    def extend(self, spec: ExtendSpec = ExtendSpec(), callback: Callback = ignore) -> Extension:
        """Merge a new tile with the original on one side and synthesize it (the paper's deep tiling)."""
        return self._one_window(extend_layout(self.exemplar, spec), callback,
                                "use grow for large outputs (it works tile by tile)")

    def tileable(self, spec: TileableSpec = TileableSpec(), callback: Callback = ignore) -> Extension:
        """A texture that tiles with itself: the same optimization on a torus (`tileable_layout`), the kept
        centre of the original bit-exact. `Extension.tile` is the whole output."""
        size = spec.size or (self.material.width, self.material.height)
        if size[0] < self.material.width or size[1] < self.material.height:
            raise invalid("size", f"{size[0]}x{size[1]}",
                          f"at least the input's {self.material.width}x{self.material.height}")
        return self._one_window(tileable_layout(self.exemplar, spec), callback,
                                "a tileable texture is made in one window: pass a smaller --size", closed=True)

    def wang(self, spec: WangSpec = WangSpec(), location: store.Location | None = None, resume: bool = False,
             callback: Callback = ignore) -> WangSet:
        """A complete Wang tile set with coloured corners (see `wang`): corner blocks, edge strips and tile
        interiors, the last two windows of the one optimization, reported as tiles through `callback`. With a
        store `location` each finished piece is kept there and `resume` continues a stopped run."""
        start = time.perf_counter()
        ew, eh = self.material.width, self.material.height
        tw, th = spec.tile or (ew, eh)
        if min(tw, th) < 64:
            raise invalid("tile", f"{tw}x{th}", "at least 64x64 pixels (pass --tile)")
        b, n = BORDER, spec.colors
        exemplar = self.material.pixels
        blocks = [exemplar[y: y + 2 * b, x: x + 2 * b] for x, y in corner_blocks(self.exemplar.permute(1, 2, 0)
                                                                                 .cpu().numpy(), n, 2 * b)]
        channels, dtype = exemplar.shape[2], exemplar.dtype
        corners = complete_set(n)
        pairs = list(itertools.product(range(n), repeat=2))  # an edge's (first, second) corner colours
        total = 2 * len(pairs) + len(corners)
        # An edge strip is the middle 2B of a window `depth` deep across the edge (`wang.STRIP_DEPTH`), synthesized
        # between the corner blocks at its ends; the largest window of the set, checked before any work.
        depth = STRIP_DEPTH * min(tw, th)
        mid = depth // 2 - b
        self.check_memory(max(tw, th) + 2 * b, depth, "pass a smaller --tile")
        # The blocks too: a store of a set with coloured edges (before the sixteenth session) has none, and is
        # refused; and the strips' depth (a tile before the thirty-fourth session).
        fingerprint = self._fingerprint("wang", spec, exemplar=store.digest(exemplar), corners=store.digest(*blocks),
                                        strip_depth=str(depth))
        job = store.open_job(location, fingerprint, resume, total) if location is not None else None
        synthesize = Windows(self, self.material, min(ew, eh), closed=True)
        indices = itertools.count()

        def piece(pixels: np.ndarray, known: np.ndarray) -> np.ndarray:
            index = next(indices)
            saved = job.piece(index) if job is not None else None
            if saved is not None:
                return saved
            t0 = time.perf_counter()
            callback(TileStarted(index, total, (0, 0, pixels.shape[1], pixels.shape[0])))
            synthesize(pixels, known, ~known, plan.tile_seed(self.options.seed, index), callback)
            if job is not None:
                job.save_piece(index, pixels)
            callback(TileFinished(index, total, time.perf_counter() - t0))
            return pixels

        def strip(length: int, horizontal: bool, first: int, second: int) -> np.ndarray:
            pixels = np.zeros((depth, length + 2 * b, channels), dtype)
            known = np.zeros(pixels.shape[:2], bool)
            for at, colour in ((0, first), (length, second)):  # built along x, turned for a vertical edge
                pixels[mid: mid + 2 * b, at: at + 2 * b] = blocks[colour] if horizontal else \
                    blocks[colour].transpose(1, 0, 2)
                known[mid: mid + 2 * b, at: at + 2 * b] = True
            if horizontal:
                return piece(pixels, known)[mid: mid + 2 * b]
            return piece(pixels.transpose(1, 0, 2).copy(), known.T.copy())[:, mid: mid + 2 * b]

        across = {pair: strip(tw, True, *pair) for pair in pairs}  # west to east: (2B, tw + 2B)
        down = {pair: strip(th, False, *pair) for pair in pairs}  # north to south: (th + 2B, 2B)
        tiles = []
        for nw, ne, se, sw in corners:
            pixels = np.zeros((th, tw, channels), dtype)
            pixels[:b] = across[nw, ne][b:, b: b + tw]
            pixels[th - b:] = across[sw, se][:b, b: b + tw]
            pixels[:, :b] = down[nw, sw][b: b + th, b:]
            pixels[:, tw - b:] = down[ne, se][b: b + th, :b]
            known = np.ones((th, tw), bool)
            known[b: th - b, b: tw - b] = False
            tiles.append(piece(pixels, known))
        return WangSet(tuple(tiles), tuple(corners), n, b, time.perf_counter() - start)

    def _one_window(self, placement: Placement, callback: Callback, advice: str, closed: bool = False) -> Extension:
        """Synthesize a layout that fits one window: the memory checked first, the result composed."""
        start = time.perf_counter()
        layout = placement.layout
        self.check_memory(layout.size[1], layout.size[0], advice)
        rgb = self.synthesize(layout, placement.extent, callback, closed=closed)
        x, y, w, h = placement.tile
        tile = rgb[:, y: y + h, x: x + w]
        tile_loss = self.loss(tile, wrap=layout.wrap) if min(w, h) >= self.encoder.min_size else float("nan")
        maps = self.material.compose(rgb, layout.synth.numpy(), placement.original[:2])
        return Extension(maps[0], rgb, placement.original, placement.tile, layout.synth.numpy(),
                         self.loss(rgb, layout.valid, layout.wrap), tile_loss, time.perf_counter() - start,
                         tuple(maps) if len(maps) > 1 else ())


    def grow(self, spec: GrowSpec = GrowSpec(), location: store.Location | None = None, resume: bool = False,
             callback: Callback = ignore, max_tiles: int | None = None, client=None) -> Tiled:
        """Grow the exemplar to `spec.size`, tile by tile, each tile beside ones already known.

        The canvas lives in a store at `location`, a directory or an fsspec URL (a temporary directory if
        None), which also makes the run resumable. With `max_tiles`, stop after that many tiles (resume later
        to go on). With a Dask distributed `client`, the tiles run on its cluster, as many at once as their
        dependencies allow; the image is the same as without (see `plan.dependencies`).
        """
        width, height = spec.size
        ew, eh = self.texture.width, self.texture.height
        if width < ew or height < eh:
            raise invalid("size", f"{width}x{height}", f"at least the exemplar's {ew}x{eh}")
        fx, fy = ANCHORS[spec.anchor]
        box = (round((width - ew) * fx), round((height - eh) * fy), ew, eh)
        tile = spec.tile or grow_tile((width, height), (ew, eh))
        # The grid is aligned with the exemplar's corner, unless one tile covers the whole output.
        whole = tile == (width, height)
        guide = None
        if spec.guide and not whole:  # one window needs no guide; a tiled grow gets the one it asked for, or none
            guide = self.guide_scale((width, height))
            if guide is None:
                coarsest = self._coarsest()
                allowed = (f"an output of at most {coarsest * ONE_WINDOW} px a side, whose coarsest stage (scale "
                           f"{coarsest}) fits one window" if coarsest else "a schedule with a coarse stage that "
                           "the exemplar is large enough for (--preset fast, or --scales with a factor above 1)")
                raise invalid("guide", f"on for {width}x{height}", allowed)
        origin = (0, 0) if whole else box[:2]
        stacked = self.material.pixels
        plan.check_job((width, height), tile, stacked.shape[2] * stacked.itemsize,
                       None if location is None or store.is_url(location) else Path(location))
        self._check_window((width, height), tile)
        cells = [t for t in plan.grid((width, height), tile, origin) if not _inside(t, box)]
        tiles = plan.grow_order(cells, box)

        def prepare(group) -> None:
            canvas = store.Canvas.create(group, (height, width, stacked.shape[2]), stacked.dtype, tile, origin)
            if guide is None:
                canvas.write(box, stacked, np.ones((eh, ew), bool))
            else:
                canvas.write((0, 0, width, height), *self._guide((width, height), box, guide, callback))

        fingerprint = self._fingerprint("grow", spec, exemplar=store.digest(stacked))
        return self._tiled(location, resume, fingerprint, tiles, prepare, box, min(ew, eh), self.material, callback,
                           max_tiles, client, whole=whole, guide=guide)

    def guide_scale(self, size: tuple[int, int]) -> int | None:
        """The scale of a tiled grow's guide: the coarsest stage (below full resolution, with statistics for
        the exemplar) if the whole output of `size` (w, h) fits one window there (`ONE_WINDOW`); None if not.
        The coarsest, measured: a guide at scale 2 left the tiles only the full-resolution stage, and gravel's
        borders scored 1.29 (1.23 from scale 4), embark_2's lbp 4.2x the tiled grow's (1.05x)."""
        coarsest = self._coarsest()
        return coarsest if coarsest and max(size) // coarsest <= ONE_WINDOW else None

    def _coarsest(self) -> int | None:
        """The schedule's coarsest stage below full resolution that the exemplar has statistics for, if any."""
        return next((s for s in self.schedule.scales if s > 1 and self._usable(s)), None)

    def _guide(self, size: tuple[int, int], box: Box, scale: int, callback: Callback) -> tuple[np.ndarray, np.ndarray]:
        """A grow's canvas and known mask, its new pixels the guide: the stages down to `scale` of the whole
        output as one window (as a grow that fits one), upsampled.

        Departure (the paper grows tile by tile; opt-in, `GrowSpec.guide`): tiles made each from its own init
        place one exemplar's worth of structure each, and embark_2's 128 px crop grown to 512 px was a lattice
        of one red cloud per tile. From a shared guide the tiles refine structure already placed across their
        borders: border mean 2.69 -> 1.88, gram 0.30x, swd 0.56x, in 0.59x the time; but gravel's borders
        0.98 -> 1.23 (docs/benchmarks.md, "A guide for tiled grows")."""
        (width, height), (x, y, w, h) = size, box
        pixels = np.zeros((height, width, self.material.pixels.shape[2]), self.material.pixels.dtype)
        pixels[y: y + h, x: x + w] = self.material.pixels
        known = np.zeros((height, width), bool)
        known[y: y + h, x: x + w] = True
        layout = Layout(self.material.rgb_of(pixels), torch.from_numpy(known), torch.from_numpy(~known))
        rgb = self.synthesize(layout, min(w, h), callback, whole=True, finest=scale)
        self.material.encode_into(pixels, rgb, ~known)
        return pixels, known

    def fill(self, image: Material | Texture, missing: np.ndarray, spec: FillSpec = FillSpec(),
             location: store.Location | None = None, resume: bool = False, callback: Callback = ignore,
             max_tiles: int | None = None, client=None) -> Tiled:
        """Synthesize the `missing` (H, W) pixels of `image` (a texture, or a material with the session's map
        kinds); the others come back bit-exact. `location`, `resume`, `max_tiles` and `client` as in `grow`."""
        image = as_material(image)
        if [m.kind for m in image.maps] != [m.kind for m in self.material.maps]:
            raise DeeptilingError(f"fill: the image's maps ({', '.join(m.kind for m in image.maps)}) are not the "
                                  f"exemplar's ({', '.join(m.kind for m in self.material.maps)})")
        if missing.shape != (image.height, image.width):
            raise invalid("mask", f"{missing.shape[1]}x{missing.shape[0]}", f"the image's size {image.width}x{image.height}")
        if not missing.any():
            raise DeeptilingError("mask: nothing to fill; no pixel is marked missing")
        if missing.all() and self.known is not None:
            raise DeeptilingError("mask: every pixel is missing, so there is nothing to learn from; "
                                  "pass an exemplar with --exemplar")
        if min(image.height, image.width) < self.encoder.min_size:
            m = self.encoder.min_size
            raise DeeptilingError(f"image: {image.width}x{image.height} is too small to fill; the network needs at "
                                  f"least {m}x{m} pixels")
        rows, cols = np.nonzero(missing)
        hole = (int(cols.min()), int(rows.min()), int(cols.max() - cols.min() + 1), int(rows.max() - rows.min() + 1))
        # A hole that fits in one tile is filled in one window; larger ones in a grid from its corner.
        tile = spec.tile or (hole[2:] if max(hole[2:]) <= ONE_WINDOW else FILL_TILE)
        self._check_window((image.width, image.height), tile)
        tiles = plan.fill_order(
            [t for t in plan.grid((image.width, image.height), tile, hole[:2])
             if missing[t[1]: t[1] + t[3], t[0]: t[0] + t[2]].any()], ~missing)

        stacked = image.pixels

        def prepare(group) -> None:
            canvas = store.Canvas.create(group, stacked.shape, stacked.dtype, tile, hole[:2])
            canvas.write((0, 0, image.width, image.height), stacked, ~missing)

        fingerprint = self._fingerprint("fill", spec, image=store.digest(stacked, missing),
                                        exemplar=store.digest(self.material.pixels,
                                                              None if self.known is None else self.known.numpy()))
        extent = min(self.texture.width, self.texture.height)
        return self._tiled(location, resume, fingerprint, tiles, prepare, None, extent, image, callback, max_tiles,
                           client)

    def _check_window(self, size: tuple[int, int], tile: tuple[int, int]) -> None:
        """`check_memory` for the largest window of a tiled job: a tile and its margin, inside the canvas."""
        w, h = (min(s, t + 2 * plan.MARGIN) for s, t in zip(size, tile))
        self.check_memory(w, h, "pass a smaller --tile")

    def _fingerprint(self, command: str, spec, **inputs: str) -> dict:
        """What a resumable job must match to be resumed: the command, every option, the spec, the network's
        weights and the digests of its `inputs`."""
        return {"command": command, "options": dataclasses.asdict(self.options), "weights": self._weights_digest(),
                "spec": dataclasses.asdict(spec), **inputs}

    def _weights_digest(self) -> str:
        """The network's weights as it runs (bf16-rounded where it runs in bf16), so a job never resumes with
        other weights than it started with."""
        return store.digest(*(t.detach().float().cpu().numpy() for t in self.encoder.state_dict().values()))

    def _tiled(self, location, resume, fingerprint, tiles, prepare, box, extent, like, callback, max_tiles,
               client, whole: bool = False, guide: int | None = None) -> Tiled:
        """Open (or resume) the job's store and run its tiles, each window synthesized as `like`'s format
        (`whole`: one window, the whole output of a grow; `guide`: the canvas holds a guide down to that
        scale)."""
        if max_tiles is not None and (isinstance(max_tiles, bool) or not isinstance(max_tiles, int) or max_tiles < 1):
            raise invalid("max_tiles", max_tiles, "a positive integer")
        start = time.perf_counter()

        def run(where: store.Location) -> tuple[store.Canvas, bool]:
            job = store.open_job(where, fingerprint, resume, len(tiles), prepare)
            canvas = job.canvas
            task = runner.TileJob(where, tuple(tiles), self.options.seed,
                                  Windows(self, like.format_only(), extent, whole=whole, guide=guide))
            runner.run_tiles(task, plan.dependencies(tiles, canvas.shape[1::-1]), job.done(), callback, client,
                             max_tiles)
            return canvas, bool(job.done().all())

        if location is not None:
            pixels, complete = run(location)
        else:
            with tempfile.TemporaryDirectory(prefix="deeptiling-") as d:
                canvas, complete = run(Path(d) / "job.zarr")
                pixels = np.asarray(canvas)
        return Tiled(pixels, tuple(tiles), box, time.perf_counter() - start, complete)


class Windows:
    """A session's `runner.WindowSynthesis`: synthesize the `synth` pixels of a window of stacked `pixels` (in
    `like`'s format) in place, beside the `known` ones.

    It pickles without its session, so a cluster can send it to workers: a worker then builds its own from the
    exemplar and options, once, on its first window (loading the weights itself unless the session was given
    an encoder)."""

    def __init__(self, session: Session, like: Material, extent: int, closed: bool = False, whole: bool = False,
                 guide: int | None = None):
        self.like, self.extent, self.closed, self.whole, self.guide = like, extent, closed, whole, guide
        self.exemplar, self.options = session.material, session.options
        self.known = None if session.known is None else session.known.numpy()
        self.encoder = session.encoder if session._encoder_given else None
        self._session: Session | None = session

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_session": None}

    def __call__(self, pixels: np.ndarray, known: np.ndarray, synth: np.ndarray, seed: int,
                 callback: Callback = ignore) -> None:
        if self._session is None:
            self._session = Session(self.exemplar, self.options, self.encoder, self.known)
        session = self._session
        made, given = torch.from_numpy(synth), torch.from_numpy(known)
        if self.guide is not None:
            # Departure (guided tiles): the tile and GUIDE_OVERLAP pixels of the guide beyond it are synthesized,
            # the tile alone kept, so that the edge a window leaves beside pixels it does not score (a light
            # line, one or two pixels) falls outside the tile, in pixels the next tile makes again from the guide.
            made = reached(made, GUIDE_OVERLAP, 1) & ~given
        layout = Layout(self.like.rgb_of(pixels), given, made)
        rgb = session.synthesize(layout, self.extent, callback, seed=seed, closed=self.closed, tiled=True,
                                 whole=self.whole, guided=self.guide)
        self.like.encode_into(pixels, rgb, synth)


def grow_tile(size: tuple[int, int], exemplar: tuple[int, int]) -> tuple[int, int]:
    """A grow's default tile: the whole output where it fits in one window (`ONE_WINDOW`), else the exemplar's
    size.

    Departure (the paper grows tile by tile, each tile the exemplar's size): a tile's statistics are asked to
    be one exemplar's, so every tile holds one exemplar's worth of each structure, and a non-stationary crop
    (one red cloud in embark_2's 128 crop) shows the tile grid as one cloud per tile. Made as one window, the
    new pixels share the exemplar's statistics between them, and no tile border exists to show."""
    if max(size) <= ONE_WINDOW:
        return size
    return exemplar


def _inside(tile: Box, box: Box) -> bool:
    return (box[0] <= tile[0] and box[1] <= tile[1] and tile[0] + tile[2] <= box[0] + box[2]
            and tile[1] + tile[3] <= box[1] + box[3])


def extend(image: Texture | np.ndarray, direction: str = ExtendSpec.direction,
           factor: tuple[float, float] = ExtendSpec.factor, options: Options = Options(),
           callback: Callback = ignore) -> Extension:
    """Extend `image` by one tile on side `direction`; see `Session.extend`."""
    return Session(image, options).extend(ExtendSpec(direction, factor), callback)
