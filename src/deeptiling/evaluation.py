"""`evaluate`: how well a synthesized region matches its exemplar, and how visible its seams are."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import Tensor

from .errors import DeeptilingError, invalid
from .layouts import Box
from .metrics import (SWD_LAYERS, Seam, band_offsets, boundary_band, box_seams, centre_crop, copy_between_tiles,
                      copy_fraction, detail, find_exemplar, fit_height_strength, map_correlation, normal_angle,
                      lbp_distance, seam_band, seam_baseline, seam_continuity, sliced_wasserstein,
                      spectrum_distance, unit_directions)
from .session import Session
from .statistics import layer_position_weights
from .texture import Texture

JSON_VERSION = 5


@dataclass(frozen=True)
class SeamScore:
    name: str
    orientation: str
    at: int
    start: int
    end: int
    score: float  # the band's worst pair: max(band)
    offsets: tuple[int, ...] = ()  # the band's pairs: 0 at the seam, k that many pixels across it
    band: tuple[float, ...] = ()  # mean discontinuity of each pair, in the order of `offsets`
    continuity: float = float("nan")  # `seam_continuity`: does structure run on across it (1) or not (0)
    continuity_exemplar: float = float("nan")  # the same of the exemplar cut in its middle, the same way

    @property
    def at_seam(self) -> float:
        """The pair at the seam alone (the score before version 2)."""
        return self.band[self.offsets.index(0)]


@dataclass(frozen=True)
class Evaluation:
    """Every metric of one result; `to_json` is the documented, stable form."""

    size: tuple[int, int]  # (width, height) of the result
    exemplar_box: Box | None  # None when the exemplar is the result's own known part (fill)
    gram: float
    swd: float
    lbp: float
    copy: float
    seams: tuple[SeamScore, ...]
    copy_tiles: float | None = None  # copies between the tiles of a grown result (`copy_between_tiles`)
    # `spectrum_distance` of the synthesized rectangle against the exemplar (0: the same period and orientation);
    # None where the synthesized pixels hold no rectangle (a grow, a fill)
    regularity: float | None = None
    # `detail`: the synthesized pixels' mean neighbour difference over the exemplar's (1: as fine-grained,
    # above: speckle, below: blur)
    detail: float = float("nan")
    seconds: float | None = None
    peak_memory_mb: float | None = None
    profiles: dict = field(default_factory=dict, compare=False, repr=False)  # seam name -> Tensor, for pictures
    synthesized: np.ndarray | None = field(default=None, compare=False, repr=False)  # (H, W) bool

    @property
    def seam_mean(self) -> float:
        """Length-weighted mean seam score; nan without seams."""
        if not self.seams:
            return float("nan")
        lengths = np.array([s.end - s.start for s in self.seams], float)
        return float(np.average([s.score for s in self.seams], weights=lengths))

    @property
    def seam_worst(self) -> float:
        return max((s.score for s in self.seams), default=float("nan"))

    @property
    def seam_median(self) -> float:
        return float(np.median([s.score for s in self.seams])) if self.seams else float("nan")

    def to_json(self) -> str:
        data = {
            "version": JSON_VERSION,
            "size": list(self.size),
            "exemplar_box": None if self.exemplar_box is None else list(self.exemplar_box),
            "metrics": {"gram": self.gram, "swd": self.swd, "lbp": self.lbp, "copy": self.copy,
                        "copy_tiles": self.copy_tiles, "regularity": self.regularity, "detail": self.detail,
                        "seam": self.seam_mean, "seam_median": self.seam_median, "seam_worst": self.seam_worst,
                        "seconds": self.seconds, "peak_memory_mb": self.peak_memory_mb},
            "seams": [{**asdict(s), "at_seam": s.at_seam} for s in self.seams],
        }
        return json.dumps(_finite(data), indent=2, sort_keys=True)


def _finite(value):
    """NaN is not JSON: it becomes null."""
    if isinstance(value, float) and not np.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_finite(v) for v in value]
    return value


def check_region(region: Box, result: Texture, exemplar: Texture) -> Box:
    x, y, w, h = region
    if (w, h) != (exemplar.width, exemplar.height):
        raise invalid("region", region, f"the exemplar's size {exemplar.width}x{exemplar.height}")
    if x < 0 or y < 0 or x + w > result.width or y + h > result.height:
        raise invalid("region", region, f"a box inside the {result.width}x{result.height} result")
    return region


def evaluate(session: Session, result: Texture, region: Box | None = None, synthesized: np.ndarray | None = None,
             seams: list[Seam] | None = None, filled: bool = False, tiles: list[Box] | None = None) -> Evaluation:
    """Score `result` against the session's exemplar.

    The exemplar's box is `region` or found verbatim in `result`. The synthesized pixels are `synthesized`
    (H, W) or every opaque pixel outside the box. The seams are `seams` or the box's sides.
    With `filled` the result is a filled image: there is no box, `synthesized` is required, and the one seam is
    the hole's whole boundary. With `tiles` (a grown result's tiles) `copy_tiles` scores copies between them.
    """
    if filled:
        return _evaluate_fill(session, result, synthesized)
    exemplar = session.texture
    if result.colour_channels != exemplar.colour_channels:
        raise DeeptilingError(f"exemplar: has {exemplar.colour_channels} colour channels, the result "
                              f"{result.colour_channels}; they must be the same kind of image")
    alpha = result.alpha()
    valid = np.ones((result.height, result.width), bool) if alpha is None else alpha > 0
    if region is None and seams is not None and synthesized is not None:
        box = None  # wholly synthesized (a Wang layout): no exemplar inside
    else:
        box = find_exemplar(result.pixels[..., : result.colour_channels],
                            exemplar.pixels[..., : exemplar.colour_channels]) if region is None else \
            check_region(region, result, exemplar)
    if synthesized is None:
        x, y, w, h = box
        synthesized = valid.copy()
        synthesized[y: y + h, x: x + w] = False
    if not synthesized.any():
        raise DeeptilingError("result: has no synthesized pixels outside the exemplar's box")
    rgb = result.rgb()
    ex_rgb = session.exemplar
    grey, ex_grey = rgb.mean(0), ex_rgb[:3].mean(0)
    seam_list = seams if seams is not None else box_seams(box, valid)
    scores, profiles = [], {}
    normals = _normals(session)
    for seam in seam_list:
        offsets = band_offsets(seam, synthesized)
        band = seam_band(rgb, seam, seam_baseline(ex_rgb, seam.orientation, normals), offsets, normals)
        means = band.mean(1)
        profiles[seam.name] = band[int(means.argmax())]  # the worst pair, along the seam
        scores.append(SeamScore(seam.name, seam.orientation, seam.at, seam.start, seam.end, float(means.max()),
                                offsets, tuple(float(m) for m in means), seam_continuity(grey, seam),
                                exemplar_continuity(ex_grey, seam.orientation)))
    scored = dataclasses.replace(_scored(session, result, rgb, synthesized, box, tuple(scores), profiles),
                                 regularity=regularity(grey, synthesized, ex_grey))
    if tiles is None:
        return scored
    return dataclasses.replace(scored, copy_tiles=copy_between_tiles(rgb, tiles, synthesized))


def exemplar_continuity(grey: Tensor, orientation: str) -> float:
    """`seam_continuity` of the exemplar (H, W) cut across its middle: what a seamless continuation scores."""
    h, w = grey.shape
    return seam_continuity(grey, Seam(orientation, w // 2, 0, h) if orientation == "vertical" else
                           Seam(orientation, h // 2, 0, w))


def regularity(grey: Tensor, synthesized: np.ndarray, exemplar: Tensor) -> float | None:
    """`spectrum_distance` of the synthesized pixels' bounding box (where it is wholly synthesized, cropped to
    the exemplar's size) against the exemplar's centre of that size; None where they hold no such box."""
    rows, cols = np.nonzero(synthesized)
    y0, y1, x0, x1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1
    if not synthesized[y0:y1, x0:x1].all():
        return None
    h, w = min(y1 - y0, exemplar.shape[0]), min(x1 - x0, exemplar.shape[1])
    if min(h, w) < 16:
        return None
    return spectrum_distance(centre_crop(grey[y0:y1, x0:x1], h, w), centre_crop(exemplar, h, w))


def _evaluate_fill(session: Session, result: Texture, synthesized: np.ndarray) -> Evaluation:
    rgb, ex_rgb = result.rgb(), session.exemplar
    valid = np.ones(synthesized.shape, bool)
    band = boundary_band(rgb, synthesized, valid, ex_rgb, _normals(session))
    offsets = tuple(k for k, rows in enumerate(band) if len(rows))
    means = [float(band[k][:, 2].mean()) for k in offsets]
    worst = offsets[int(np.argmax(means))]
    score = SeamScore("boundary", "boundary", 0, 0, len(band[0]), max(means), offsets, tuple(means))
    return _scored(session, result, rgb, synthesized, None, (score,), {"boundary": band[worst]})


def _scored(session: Session, result: Texture, rgb: Tensor, synthesized: np.ndarray, box: Box | None,
            seams: tuple[SeamScore, ...], profiles: dict) -> Evaluation:
    """The region metrics of the `synthesized` pixels, with the seams already scored."""
    mask = torch.from_numpy(synthesized)
    ex_rgb = session.exemplar
    return Evaluation(
        size=(result.width, result.height), exemplar_box=box, gram=session.loss(rgb, mask),
        swd=swd(session, rgb, mask), lbp=lbp_distance(_grey(rgb), synthesized, _grey(ex_rgb)),
        copy=copy_fraction(rgb, synthesized, ex_rgb), detail=detail(rgb, mask, ex_rgb, _normals(session)),
        seams=seams, profiles=profiles, synthesized=synthesized)


def _normals(session: Session) -> bool:
    """Whether the session's texture is a normal map, whose neighbours are compared by the angle between them."""
    return session.material.maps[0].kind == "normal"


def _grey(rgb: Tensor) -> np.ndarray:
    return (rgb.mean(0).numpy() * 255).astype(np.uint8)


def swd(session: Session, rgb: Tensor, mask: Tensor) -> float:
    """Mean over SWD_LAYERS of the sliced Wasserstein distance between the features of the `mask` positions
    of `rgb` and those of the exemplar (`Session.features`)."""
    with torch.no_grad():
        ours = session.features(rgb, SWD_LAYERS)
        theirs = session.features(session.exemplar, SWD_LAYERS)
    distances = []
    for layer in SWD_LAYERS:
        inside = layer_position_weights(mask, session.encoder.stride(layer)).flatten() > 0
        a = ours[layer][0].flatten(1).T[inside.to(ours[layer].device)].cpu()
        b = theirs[layer][0].flatten(1).T.cpu()
        if len(a) == 0:
            raise DeeptilingError("result: the synthesized region is too thin to score at "
                                  f"{layer} ({session.encoder.stride(layer)} px cells)")
        distances.append(sliced_wasserstein(a, b, unit_directions(a.shape[1])))
    return float(np.mean(distances))


@dataclass(frozen=True)
class SetEvaluation:
    """A material's evaluation: every map against its own exemplar map, and how the maps agree."""

    maps: dict[str, Evaluation]  # kind -> that map alone, scored as `evaluate` scores a texture
    # "a/b" -> (exemplar, result): the correlation of two maps' values (`map_correlation`), normal maps left out.
    correlations: dict[str, tuple[float, float]]
    # (exemplar, result): mean angle in degrees between the normal map and the normals of the height map
    # (`normal_angle`, strength fitted on the exemplar); None without both maps.
    normal_angle: tuple[float, float] | None

    def to_json(self) -> str:
        data = {
            "version": JSON_VERSION,
            "maps": {kind: json.loads(e.to_json()) for kind, e in self.maps.items()},
            "consistency": {"correlations": {k: {"exemplar": a, "result": b} for k, (a, b) in self.correlations.items()},
                            "normal_angle": None if self.normal_angle is None else
                            {"exemplar": self.normal_angle[0], "result": self.normal_angle[1]}},
        }
        return json.dumps(_finite(data), indent=2, sort_keys=True)


def evaluate_set(session: Session, results: list[Texture], synthesized: np.ndarray, **how) -> SetEvaluation:
    """Score each map of a material result (`results`, in the session's map order) as `evaluate` does, each
    against its own exemplar map (`how`: evaluate's region, seams, filled, tiles), and the maps' agreement in
    the `synthesized` pixels against the exemplar's."""
    maps = {}
    for m, result in zip(session.material.maps, results):
        alone = Session(m, session.options, encoder=session.encoder,
                        known=None if session.known is None else session.known.numpy())
        maps[m.kind] = evaluate(alone, result, synthesized=synthesized, **how)
    kinds = [m.kind for m in session.material.maps]
    rgb = torch.cat([r.rgb() for r in results])
    ex = session.exemplar
    inside = torch.from_numpy(synthesized)
    everywhere = torch.ones(ex.shape[1:], dtype=torch.bool) if session.known is None else session.known
    part = {k: slice(3 * i, 3 * i + 3) for i, k in enumerate(kinds)}
    correlations = {f"{a}/{b}": (map_correlation(ex[part[a]], ex[part[b]], everywhere),
                                 map_correlation(rgb[part[a]], rgb[part[b]], inside))
                    for i, a in enumerate(kinds) for b in kinds[i + 1:] if "normal" not in (a, b)}
    angle = None
    if "normal" in part and "height" in part:
        strength = fit_height_strength(ex[part["normal"]], ex[part["height"]])
        angle = (normal_angle(ex[part["normal"]], ex[part["height"]], everywhere, strength),
                 normal_angle(rgb[part["normal"]], rgb[part["height"]], inside, strength))
    return SetEvaluation(maps, correlations, angle)
