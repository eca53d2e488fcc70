"""Quality metrics of a synthesized region against its exemplar (defined in docs/evaluate.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy import ndimage
from torch import Tensor

from .errors import DeeptilingError
from .material import decode_normals, normals_from_height, unit_normals

SWD_LAYERS = ("relu1_1", "relu2_1", "relu3_1", "relu4_1")
LBP_SETTINGS = ((8, 1), (16, 2))
COPY_PATCH = 8
# A patch counts as copied when its RMS difference to some exemplar patch is at most this (RGB in [0, 1]).
COPY_TOLERANCE = 2 / 255
COPY_SAMPLES = 1024
# Flat patches (a white background, a uniform stroke) match anything flat; they say nothing about copying,
# so only patches whose standard deviation is at least this count.
COPY_MIN_STD = 4 / 255


@dataclass(frozen=True)
class Seam:
    """A straight line where known pixels meet synthesized ones."""

    orientation: str  # "vertical": between columns at-1 and at; "horizontal": between rows at-1 and at
    at: int
    start: int  # first row (vertical) or column (horizontal) along the seam
    end: int  # one past the last
    name: str = ""


def find_exemplar(result: np.ndarray, exemplar: np.ndarray) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the place where `exemplar`'s colour pixels appear verbatim in `result`."""
    h, w = exemplar.shape[:2]
    big_h, big_w = result.shape[:2]
    if h > big_h or w > big_w:
        raise DeeptilingError(f"exemplar: {w}x{h} is larger than the result's {big_w}x{big_h}")
    first = exemplar[0, 0]
    candidates = np.argwhere((result[: big_h - h + 1, : big_w - w + 1] == first).all(axis=2))
    for y, x in candidates:
        if np.array_equal(result[y, x: x + w], exemplar[0]) and np.array_equal(result[y: y + h, x: x + w],
                                                                                 exemplar):
            return int(x), int(y), w, h
    raise DeeptilingError("exemplar: not found verbatim in the result; pass --region x,y,w,h to say where it is")


def box_seams(box: tuple[int, int, int, int], valid: np.ndarray) -> list[Seam]:
    """The seams along the sides of `box` that border other valid pixels of an (H, W) image."""
    x, y, w, h = box
    big_h, big_w = valid.shape
    seams = []
    if x > 0 and valid[y: y + h, x - 1].any():
        seams.append(Seam("vertical", x, y, y + h, "left"))
    if x + w < big_w and valid[y: y + h, x + w].any():
        seams.append(Seam("vertical", x + w, y, y + h, "right"))
    if y > 0 and valid[y - 1, x: x + w].any():
        seams.append(Seam("horizontal", y, x, x + w, "top"))
    if y + h < big_h and valid[y + h, x: x + w].any():
        seams.append(Seam("horizontal", y + h, x, x + w, "bottom"))
    return seams


def _pair_differences(rgb: Tensor, orientation: str, normals: bool = False) -> Tensor:
    """Mean absolute colour difference of every pair of neighbouring columns (vertical) or rows, per pixel;
    for a normal map (`normals`), the angle between the two pixels' unit normals, in radians."""
    a, b = (rgb[:, :, 1:], rgb[:, :, :-1]) if orientation == "vertical" else (rgb[:, 1:], rgb[:, :-1])
    if normals:
        cos = (unit_normals(decode_normals(a)) * unit_normals(decode_normals(b))).sum(0)
        return torch.arccos(cos.clamp(-1, 1))
    return (a - b).abs().mean(0)  # vertical: (H, W-1), pair (x-1, x) at index x-1; horizontal: (H-1, W)


# A seam is scored over a band: the pair of neighbouring columns (rows) that meet at it and the next
# SEAM_BAND - 1 pairs on each side that holds synthesized pixels, so a line one pixel inside a tile counts
# as much as one at the seam itself.
SEAM_BAND = 4


def band_offsets(seam: Seam, synthesized: np.ndarray) -> tuple[int, ...]:
    """The pair offsets scored for `seam`: 0 is the pair (at - 1, at), k the pair (at - 1 + k, at + k).

    Within SEAM_BAND - 1 of 0, inside the image, and touching a synthesized pixel along the seam: pairs
    that lie wholly in the known pixels are the exemplar's own and say nothing of the synthesis."""
    along = synthesized[seam.start: seam.end].T if seam.orientation == "vertical" else \
        synthesized[:, seam.start: seam.end]  # (across, along)
    return tuple(k for k in range(1 - SEAM_BAND, SEAM_BAND)
                 if k == 0 or (0 <= seam.at - 1 + k and seam.at + k < len(along)
                               and (along[seam.at - 1 + k].any() or along[seam.at + k].any())))


def seam_band(rgb: Tensor, seam: Seam, baseline: float, offsets: tuple[int, ...], normals: bool = False) -> Tensor:
    """(len(offsets), seam length): |difference| of each pair of the band per pixel along the seam (the angle,
    for `normals`), over `baseline`."""
    d = _pair_differences(rgb, seam.orientation, normals)
    lines = [d[seam.start: seam.end, seam.at - 1 + k] if seam.orientation == "vertical" else
             d[seam.at - 1 + k, seam.start: seam.end] for k in offsets]
    return torch.stack(lines) / baseline


def seam_baseline(exemplar: Tensor, orientation: str, normals: bool = False) -> float:
    """The exemplar's own mean difference between neighbouring columns (vertical) or rows (horizontal)."""
    return float(_pair_differences(exemplar, orientation, normals).mean())


def seam_score(rgb: Tensor, seam: Seam, exemplar: Tensor, synthesized: np.ndarray) -> float:
    """The band's worst mean discontinuity relative to the exemplar's interior: 1.0 is as smooth as the
    texture, and a line beside the seam scores as one at it."""
    band = seam_band(rgb, seam, seam_baseline(exemplar, seam.orientation), band_offsets(seam, synthesized))
    return float(band.mean(1).max())


def roughness(rgb: Tensor, mask: Tensor, normals: bool = False) -> float:
    """Mean difference of the pairs of 4-neighbours that both lie in `mask` (H, W) (see `_pair_differences`);
    nan where no such pair is."""
    across, down = _pair_differences(rgb, "vertical", normals), _pair_differences(rgb, "horizontal", normals)
    pairs = torch.cat([across[mask[:, 1:] & mask[:, :-1]], down[mask[1:] & mask[:-1]]])
    return float(pairs.mean()) if len(pairs) else float("nan")


def detail(rgb: Tensor, mask: Tensor, exemplar: Tensor, normals: bool = False) -> float:
    """How fine-grained the `mask` pixels of `rgb` are against the exemplar: the ratio of their `roughness`.
    1 is as fine-grained; above is speckle (pixel noise the Gram matrices let through), below is blur."""
    full = torch.ones(exemplar.shape[1:], dtype=torch.bool)
    return roughness(rgb, mask, normals) / roughness(exemplar, full, normals)


def sliced_wasserstein(a: Tensor, b: Tensor, directions: Tensor) -> float:
    """Squared sliced 2-Wasserstein distance between point sets a (N, C) and b (M, C).

    Both are projected on the unit `directions` (K, C); the sorted projections are compared at matching
    quantiles (the larger set is resampled to the smaller's count by linear interpolation).
    """
    pa, _ = (a @ directions.T).sort(dim=0)
    pb, _ = (b @ directions.T).sort(dim=0)
    n = min(len(pa), len(pb))
    return float((_quantiles(pa, n) - _quantiles(pb, n)).pow(2).mean())


def _quantiles(sorted_values: Tensor, n: int) -> Tensor:
    if len(sorted_values) == n:
        return sorted_values
    position = torch.linspace(0, len(sorted_values) - 1, n)
    low = position.floor().long()
    high = position.ceil().long()
    frac = (position - low)[:, None]
    return sorted_values[low] * (1 - frac) + sorted_values[high] * frac


def unit_directions(channels: int, seed: int = 0) -> Tensor:
    """A fixed, seeded set of `channels` unit vectors in R^channels."""
    d = torch.randn(channels, channels, generator=torch.Generator().manual_seed(seed))
    return d / d.norm(dim=1, keepdim=True)


def lbp_histogram(grey: np.ndarray, mask: np.ndarray, points: int, radius: int) -> np.ndarray:
    """Normalized histogram of uniform local binary patterns (P, R) of `grey` over the `mask` pixels."""
    from skimage.feature import local_binary_pattern  # deferred: slow to import

    codes = local_binary_pattern(grey, points, radius, method="uniform")[mask]
    hist = np.bincount(codes.astype(np.int64), minlength=points + 2).astype(np.float64)
    return hist / max(hist.sum(), 1)


def chi_square(p: np.ndarray, q: np.ndarray) -> float:
    """χ² distance 0.5 * sum (p - q)^2 / (p + q) between two normalized histograms; 0 to 1."""
    total = p + q
    nz = total > 0
    return float(0.5 * ((p[nz] - q[nz]) ** 2 / total[nz]).sum())


def lbp_distance(grey: np.ndarray, mask: np.ndarray, exemplar_grey: np.ndarray) -> float:
    """Mean over (P, R) in LBP_SETTINGS of the χ² distance of uniform LBP histograms."""
    full = np.ones(exemplar_grey.shape, bool)
    return float(np.mean([chi_square(lbp_histogram(grey, mask, p, r), lbp_histogram(exemplar_grey, full, p, r))
                          for p, r in LBP_SETTINGS]))


def patches(rgb: Tensor, size: int) -> Tensor:
    """Every size x size patch of (3, H, W) as rows of a ((H-size+1)*(W-size+1), 3*size*size) matrix."""
    return rgb[None].unfold(2, size, 1).unfold(3, size, 1)[0].permute(1, 2, 0, 3, 4).reshape(
        -1, rgb.shape[0] * size * size)


def copy_fraction(rgb: Tensor, mask: np.ndarray, exemplar: Tensor, seed: int = 0) -> float:
    """Fraction of synthesized pixels whose 8x8 neighbourhood (the pixel at its top-left) is a near-verbatim
    copy of some exemplar patch: RMS difference at most COPY_TOLERANCE. Estimated on up to COPY_SAMPLES
    seeded random pixels whose neighbourhood lies wholly in the synthesized region and is not flat (standard
    deviation at least COPY_MIN_STD); nan when there is none."""
    query = _copy_queries(rgb, torch.from_numpy(mask), seed)
    if query is None:
        return float("nan")
    return float((_nearest_rms(query[1], patches(exemplar, COPY_PATCH)) <= COPY_TOLERANCE).float().mean())


def copy_between_tiles(rgb: Tensor, tiles, synthesized: np.ndarray, seed: int = 0) -> float:
    """`copy_fraction` between the tiles of a grown result: the fraction of sampled synthesized
    neighbourhoods that are a near-verbatim copy of a neighbourhood in another tile (`tiles`: boxes x, y, w, h;
    a patch belongs to the tile it lies wholly in). Equal tiles score 1; tiles grown from their own noise, 0."""
    height, width = synthesized.shape
    owner = torch.full((height, width), -1)
    for i, (x, y, w, h) in enumerate(tiles):
        owner[y: y + h, x: x + w] = i
    k = COPY_PATCH
    # A patch's tile, or -1 when it straddles two: the top-left and bottom-right pixels agree.
    patch_owner = torch.where(owner[: height - k + 1, : width - k + 1] == owner[k - 1:, k - 1:],
                              owner[: height - k + 1, : width - k + 1], -1).flatten()
    query = _copy_queries(rgb, torch.from_numpy(synthesized), seed, patch_owner >= 0)
    if query is None:
        return float("nan")
    chosen, rows = query
    best = torch.full((len(rows),), float("inf"))
    for i, (x, y, w, h) in enumerate(tiles):
        if min(w, h) < k:
            continue
        others = patch_owner[chosen] != i
        if others.any():
            best[others] = torch.minimum(best[others],
                                         _nearest_rms(rows[others], patches(rgb[:, y: y + h, x: x + w], k)))
    return float((best <= COPY_TOLERANCE).float().mean())


def _copy_queries(rgb: Tensor, mask: Tensor, seed: int, eligible: Tensor | None = None) -> tuple[Tensor, Tensor] | None:
    """Up to COPY_SAMPLES seeded random positions whose 8x8 neighbourhood lies in `mask`, is not flat and (if
    given) is `eligible` (flat over the patch grid), as (flat indices into the patch grid, patch rows); None
    when there is none."""
    k = COPY_PATCH
    whole = torch.nn.functional.avg_pool2d(mask.float()[None, None], k, stride=1)[0, 0] > 1 - 1e-6
    all_patches = patches(rgb, k)
    textured = all_patches.std(dim=1) >= COPY_MIN_STD
    candidates = (whole.flatten() & textured & (True if eligible is None else eligible)).nonzero()[:, 0]
    if len(candidates) == 0:
        return None
    g = torch.Generator().manual_seed(seed)
    chosen = candidates[torch.randperm(len(candidates), generator=g)[:COPY_SAMPLES]]
    return chosen, all_patches[chosen]


def _nearest_rms(query: Tensor, reference: Tensor) -> Tensor:
    """Each query row's RMS difference to its nearest `reference` row."""
    query_sq = query.pow(2).sum(1, keepdim=True)
    best = torch.full((len(query),), float("inf"))
    for chunk in reference.split(16384):  # squared distances |q|^2 - 2 q.b + |b|^2, by chunks
        d = query_sq - 2 * query @ chunk.T + chunk.pow(2).sum(1)
        best = torch.minimum(best, d.min(1).values)
    return best.clamp_min(0).div(query.shape[1]).sqrt()


def wrap_seams(width: int, height: int) -> list[Seam]:
    """The seams where four copies of a `width` x `height` tileable texture meet, laid out 2 x 2."""
    return [Seam("vertical", width, 0, 2 * height, "wrap vertical"),
            Seam("horizontal", height, 0, 2 * width, "wrap horizontal")]


def tileable_seams(synthesized: np.ndarray) -> list[Seam]:
    """The seams of a tileable texture laid out 2 x 2, `synthesized` (H, W) one copy's new pixels: where the
    copies meet (`wrap_seams`), and the sides of the part it kept, where that part meets the band made around
    it (the left and top sides in the bottom-right copy, the others in the top-left one, so that none lies at
    the picture's edge). A band made to join across the wrap can still break where it meets what it continues
    (with the region term it did: docs/benchmarks.md, "The tileable band's three probes"), and a line there must
    count as one at the wrap does."""
    height, width = synthesized.shape
    seams = wrap_seams(width, height)
    rows, cols = np.flatnonzero((~synthesized).any(1)), np.flatnonzero((~synthesized).any(0))
    if len(rows):
        (x0, x1), (y0, y1) = (int(cols[0]), int(cols[-1]) + 1), (int(rows[0]), int(rows[-1]) + 1)
        sides = [Seam("vertical", x0 + width, y0 + height, y1 + height, "kept left"),
                 Seam("vertical", x1, y0, y1, "kept right"),
                 Seam("horizontal", y0 + height, x0 + width, x1 + width, "kept top"),
                 Seam("horizontal", y1, x0, x1, "kept bottom")]
        seams += [s for s, inside in zip(sides, (x0 > 0, x1 < width, y0 > 0, y1 < height)) if inside]
    return seams


def grid_seams(tiles, exemplar_box, synthesized: np.ndarray) -> list[Seam]:
    """Every side shared by two cells of a tiled result (its tiles and the exemplar's box), each named after
    the tile it belongs to, where at least one side of it was synthesized."""
    cells = list(tiles) + ([exemplar_box] if exemplar_box is not None else [])
    height, width = synthesized.shape
    seams = []
    for i, (x, y, w, h) in enumerate(cells):
        name = f"tile {i}" if i < len(tiles) else "exemplar"
        if x + w < width and (synthesized[y: y + h, x + w - 1].any() or synthesized[y: y + h, x + w].any()):
            seams.append(Seam("vertical", x + w, y, y + h, f"{name} right"))
        if y + h < height and (synthesized[y + h - 1, x: x + w].any() or synthesized[y + h, x: x + w].any()):
            seams.append(Seam("horizontal", y + h, x, x + w, f"{name} bottom"))
    return seams


def boundary_band(rgb: Tensor, synthesized: np.ndarray, valid: np.ndarray, exemplar: Tensor,
                  normals: bool = False) -> list[Tensor]:
    """For a ragged boundary (a filled hole), the band of `seam_band`: for each offset k < SEAM_BAND, every pair
    of 4-neighbours that crosses from distance k to k + 1 of the known pixels (0: a known pixel and a filled
    one), as rows (x, y, ratio) at the pair's nearer pixel; ratio = the pair's mean absolute colour difference
    over the exemplar's mean for neighbours in the same direction. For a straight seam these are exactly the
    column pairs of `seam_band`."""
    known = valid & ~synthesized
    # 0 on known pixels, else the 4-neighbour distance to them, so that a pixel beside the boundary is 1.
    distance = ndimage.distance_transform_cdt(~known, metric="taxicab") if known.any() else \
        np.full(known.shape, np.iinfo(np.int32).max)
    distance = np.where(valid, distance, -1)
    bands = [[] for _ in range(SEAM_BAND)]
    for orientation in ("vertical", "horizontal"):
        d = _pair_differences(rgb, orientation, normals).numpy() / seam_baseline(exemplar, orientation, normals)
        a, b = (distance[:, :-1], distance[:, 1:]) if orientation == "vertical" else (distance[:-1], distance[1:])
        near = np.minimum(a, b)
        crossing = (np.abs(a - b) == 1) & (near >= 0) & (near < SEAM_BAND)
        ys, xs = np.nonzero(crossing)
        first = a[ys, xs] < b[ys, xs]  # the nearer pixel is the pair's first one
        px = np.where(first | (orientation == "horizontal"), xs, xs + 1)
        py = np.where(first | (orientation == "vertical"), ys, ys + 1)
        for k in range(SEAM_BAND):
            at = near[ys, xs] == k
            bands[k].append(np.stack([px[at], py[at], d[ys[at], xs[at]]], axis=1))
    return [torch.from_numpy(np.concatenate(rows).astype(np.float32)) for rows in bands]


# Consistency of a material's maps with each other (docs/evaluate.md).

def map_correlation(a: Tensor, b: Tensor, mask: Tensor) -> float:
    """Pearson correlation, over the `mask` (H, W) pixels, of two maps' channel means (3, H, W each): how
    one map's values follow the other's (an albedo's brightness and the height, say)."""
    x, y = a.mean(0)[mask].double(), b.mean(0)[mask].double()
    x, y = x - x.mean(), y - y.mean()
    denominator = float(x.norm() * y.norm())
    return float((x * y).sum()) / denominator if denominator > 0 else float("nan")


# Strengths tried when fitting how a height map's slopes became its normal map (n ~ (-s dh/dx, s dh/dy, 1)).
HEIGHT_STRENGTHS = tuple(float(v) for v in np.geomspace(0.25, 256, 41))


def normal_angle(normal_rgb: Tensor, height_rgb: Tensor, mask: Tensor, strength: float) -> float:
    """Mean angle, in degrees, over the `mask` pixels, between a normal map and the normals computed from a
    height map with `strength` (`normals_from_height`)."""
    given = unit_normals(decode_normals(normal_rgb))
    derived = normals_from_height(height_rgb.mean(0), strength)
    cos = (given * derived).sum(0).clamp(-1, 1)
    return float(torch.rad2deg(torch.arccos(cos))[mask].mean())


def fit_height_strength(normal_rgb: Tensor, height_rgb: Tensor) -> float:
    """The strength (of HEIGHT_STRENGTHS) with which the exemplar's height best explains its normal map."""
    everywhere = torch.ones(normal_rgb.shape[1:], dtype=torch.bool)
    return min(HEIGHT_STRENGTHS, key=lambda s: normal_angle(normal_rgb, height_rgb, everywhere, s))


# The periodogram is smoothed over this many frequency bins a side before the log: an unsmoothed one is so
# noisy that two halves of one random texture differ as much as a grid and noise do.
SPECTRUM_SMOOTHING = 5


def log_spectrum(grey: Tensor) -> Tensor:
    """(H, W) -> (H, W): the log power spectrum of a grey image, its mean removed and Hann-windowed (no
    leakage from the crop's edges), normalized to unit total power (contrast does not count), smoothed."""
    h, w = grey.shape
    window = torch.hann_window(h, periodic=False)[:, None] * torch.hann_window(w, periodic=False)[None]
    power = torch.fft.fft2((grey - grey.mean()) * window).abs().pow(2)
    power = torch.fft.fftshift(power / power.sum().clamp_min(1e-12))
    k = SPECTRUM_SMOOTHING
    smooth = torch.nn.functional.avg_pool2d(power[None, None], k, stride=1, padding=k // 2,
                                            count_include_pad=False)[0, 0]
    return torch.log(smooth + 1e-10)


def spectrum_distance(a: Tensor, b: Tensor) -> float:
    """Regularity: the mean absolute difference between the log power spectra (`log_spectrum`) of two grey
    images (H, W) of one size. A texture continued with its period and orientation is close to its exemplar
    (the power spectrum ignores where the pattern starts); a wobbly grid smears the exemplar's peaks and is far."""
    return float((log_spectrum(a) - log_spectrum(b)).abs().mean())


def centre_crop(image: Tensor, height: int, width: int) -> Tensor:
    """The centre `height` x `width` of (..., H, W)."""
    top, left = (image.shape[-2] - height) // 2, (image.shape[-1] - width) // 2
    return image[..., top: top + height, left: left + width]


# Continuity compares the strips CONTINUITY_GAP to CONTINUITY_GAP + CONTINUITY_WIDTH pixels away on either side
# of a seam: far enough that the seam correction's blend does not make them alike by itself.
CONTINUITY_GAP = 4
CONTINUITY_WIDTH = 16


def seam_continuity(grey: Tensor, seam: Seam) -> float:
    """Whether structure runs on across `seam`: the correlation of the two strips' profiles along it (each
    strip's mean across the seam). Rows of bricks that meet score near 1, rows offset by half a row near -1,
    and structure that does not continue near 0 (as does any texture whose structure is smaller than the gap).
    nan where a strip leaves the image or a profile is flat."""
    g, w = CONTINUITY_GAP, CONTINUITY_WIDTH
    image = grey if seam.orientation == "vertical" else grey.T  # the seam between columns at-1 and at
    if seam.at - g - w < 0 or seam.at + g + w > image.shape[1]:
        return float("nan")
    rows = slice(seam.start, seam.end)
    before = image[rows, seam.at - g - w: seam.at - g].mean(1)
    after = image[rows, seam.at + g: seam.at + g + w].mean(1)
    before, after = before - before.mean(), after - after.mean()
    norm = float(before.norm() * after.norm())
    return float((before * after).sum()) / norm if norm > 1e-12 else float("nan")
