"""Gradient-domain seam correction of the synthesized pixels, with the known pixels as Dirichlet boundary."""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu
from torch import Tensor

from .statistics import known_distance

NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0))
# The width of the band of new pixels beside the known ones that the correction changes. Rescored on the
# forty seam-off extends of docs/benchmarks.md (ten shared textures, four directions), band seam median and
# worst: 1.10 and 2.28 for 8 px, 1.09 and 2.31 for 16 px (twice the change to the tile's pixels); the
# screened correction this replaced gave 1.35 and 2.44.
SEAM_WIDTH = 8
# New pixels within this distance of a known one are the optimization's least constrained: of their gradients
# only the part along the boundary is kept (`seam_correction`, `across_weight`). Rescored on the forty seam-off
# extends of docs/benchmarks.md ("The untrusted pixels"), band seam median and worst: 1.05 and 2.00 keeping
# them all, 0.87 and 1.76 for 2 px.
UNTRUSTED = 2.0


def boundary_normal(distance: np.ndarray, wrap: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The unit gradient (y, x) of a distance field (H, W): the direction away from the known pixels; 0 where
    the field is flat. Central differences (one-sided at the edges, or across them on a torus)."""
    if wrap:
        gy = (np.roll(distance, -1, 0) - np.roll(distance, 1, 0)) / 2
        gx = (np.roll(distance, -1, 1) - np.roll(distance, 1, 1)) / 2
    else:
        gy, gx = np.gradient(distance)
    length = np.hypot(gy, gx)
    length[length == 0] = 1.0
    return gy / length, gx / length


def across_weight(normal: tuple[np.ndarray, np.ndarray], p: tuple[np.ndarray, np.ndarray],
                  q: tuple[np.ndarray, np.ndarray], step: tuple[int, int]) -> np.ndarray:
    """Per pair of neighbours p, q = p + `step`: 1 - (n.e)^2, n the `boundary_normal` at the pair (the mean of
    p's and q's, normalized) and e the unit step. The part of a gradient along e that lies along the boundary,
    for a gradient along e (the projection I - n n^T without its cross term): 0 across a straight seam, 1
    along it, 1/2 each way on a diagonal."""
    ny, nx = (normal[0][p] + normal[0][q]) / 2, (normal[1][p] + normal[1][q]) / 2
    length = np.hypot(ny, nx)
    length[length == 0] = 1.0
    return 1.0 - ((ny * step[0] + nx * step[1]) / length) ** 2


def seam_correction(canvas: Tensor, known: Tensor, synth: Tensor, width: float, wrap: bool = False,
                    untrusted: float = UNTRUSTED) -> Tensor:
    """Poisson correction (Perez et al. 2003, "Poisson image editing") of the `synth` pixels of `canvas`
    (3, H, W) within `width` pixels of a known one; every other pixel stays as it is.

    The new values x of that band minimize, over 4-neighbour pairs (p, q) with p in the band and q valid,
        sum ((x_p - x_q) - g_pq)^2,
    with x_q fixed where q is not in the band. Between two synthesized pixels the guidance g_pq = t_p - t_q
    keeps the texture's own gradients (t: the synthesized image), so the jump the synthesis left at the seam
    is spread evenly across the band, and the band's far edge joins the untouched pixels beyond it. Across the
    seam (q known) g_pq = 0: no edge there. Departure: the screened correction this replaced continued the
    known side's last gradient instead, which doubled an edge that ends at the seam (swl_input, whose last
    known pair is 2.5 times the mean step: an 8 px band scored 1.6 to 2.4 with that gradient continued, 1.02
    to 1.06 without), and its screening left a fifth of every jump at the seam (a 7.75 jump left 2.44).
    Departure (the line beside the seam): the new pixels within `untrusted` of a known one are an outlier of
    the optimization. They lag behind the rest from the coarsest stage on (on embark_3 the first two new
    columns kept a red that the stages after it moved away from; the first had half the interior's gradient),
    and keeping their gradients to the pixels beyond moved that step one or two pixels into the tile. Their
    guidance keeps only its part along the boundary (`across_weight`): none across a straight seam, so that
    they bridge it, all along it. `untrusted` 0 keeps every gradient.
    Pixels neither known nor synthesized are left out (a free, Neumann boundary). With `wrap` the canvas is a
    torus: neighbours across an edge are on the opposite edge, and so is the distance to the known pixels.
    """
    known_np, synth_np = known.numpy(), synth.numpy()
    distance = known_distance(known, wrap).numpy()
    band = synth_np & (distance <= width)
    height, width_px = band.shape
    ys, xs = np.nonzero(band)
    n = len(ys)
    if n == 0:
        return canvas
    normal = boundary_normal(distance, wrap)
    index = np.full((height, width_px), -1, np.int64)
    index[ys, xs] = np.arange(n)
    image = canvas.double().numpy()
    t = image[:, ys, xs]  # (3, n)
    # A vanishing screening toward t keeps a piece of the band that touches no fixed pixel (walled in by
    # pixels that are neither known nor synthesized) at its own values instead of leaving it undetermined.
    diagonal = np.full(n, 1e-9)
    rhs = 1e-9 * t
    rows, cols = [], []
    for dy, dx in NEIGHBOURS:
        qy, qx = ys + dy, xs + dx
        if wrap:
            qy, qx = qy % height, qx % width_px
        inside = (qy >= 0) & (qy < height) & (qx >= 0) & (qx < width_px)
        qy_c, qx_c = np.clip(qy, 0, height - 1), np.clip(qx, 0, width_px - 1)
        q_band = inside & band[qy_c, qx_c]
        q_known = inside & known_np[qy_c, qx_c]
        q_fixed = inside & synth_np[qy_c, qx_c] & ~q_band  # synthesized, beyond the band
        diagonal += q_band | q_known | q_fixed
        p = np.nonzero(q_band)[0]  # both in the band: the texture's gradient (an untrusted pair's along the boundary)
        rows.append(p)
        cols.append(index[qy[p], qx[p]])
        weight = across_weight(normal, (ys[p], xs[p]), (qy[p], qx[p]), (dy, dx))
        weight[np.minimum(distance[ys[p], xs[p]], distance[qy[p], qx[p]]) > untrusted] = 1.0
        rhs[:, p] += weight * (t[:, p] - image[:, qy[p], qx[p]])
        p = np.nonzero(q_fixed)[0]  # x_q = t_q, so the pair asks for x_p = t_p
        rhs[:, p] += t[:, p]
        p = np.nonzero(q_known)[0]  # across the seam: x_p = k_q
        rhs[:, p] += image[:, qy[p], qx[p]]
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    matrix = csc_matrix((np.concatenate([diagonal, -np.ones(len(rows))]),
                         (np.concatenate([np.arange(n), rows]), np.concatenate([np.arange(n), cols]))),
                        shape=(n, n))
    solved = splu(matrix).solve(rhs.T).T  # one factorization, three channels
    out = canvas.clone()
    out[:, ys, xs] = torch.from_numpy(solved).float().clamp(0, 1)
    return out
