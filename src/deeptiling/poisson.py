"""Gradient-domain seam correction of the synthesized pixels, with the known pixels as Dirichlet boundary."""

from __future__ import annotations

import numpy as np
import torch
from scipy.sparse import csc_matrix
from scipy.sparse.linalg import splu
from torch import Tensor

NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0))
# Pixels over which the correction fades into the synthesized texture. On the ten shared textures (right,
# applied to the same optimized tiles) decay 4, 8 and 16 gave mean seam 1.06, 1.08 and 1.12 and raised the
# tile's Gram loss by a median 3%, 16% and 67%: the shorter the fade, the less of the texture it touches.
SEAM_DECAY = 4.0


def seam_correction(canvas: Tensor, known: Tensor, synth: Tensor, decay: float, wrap: bool = False) -> Tensor:
    """Screened Poisson correction of the `synth` pixels of `canvas` (3, H, W); known pixels stay as they are.

    The new values x minimize, over 4-neighbour pairs (p, q) with p synthesized and q valid,
        sum ((x_p - x_q) - g_pq)^2 + lambda * sum_p (x_p - t_p)^2,    lambda = 1 / decay^2,
    where t is the synthesized image. Between two synthesized pixels the guidance g_pq = t_p - t_q keeps the
    texture's own gradients. Across the seam (q known) the guidance continues the known side's gradient,
    g_pq = k_q - k_q' with q' the known pixel beyond q (0 where there is none), instead of the jump that the
    synthesis left. The screening term confines the correction to about `decay` pixels from the seam.
    Pixels neither known nor synthesized are left out (a free, Neumann boundary). With `wrap` the canvas is a
    torus: a pixel's neighbours across an edge are on the opposite edge.
    """
    known_np, synth_np = known.numpy(), synth.numpy()
    height, width = synth_np.shape
    index = np.full((height, width), -1, np.int64)
    ys, xs = np.nonzero(synth_np)
    n = len(ys)
    if n == 0:
        return canvas
    index[ys, xs] = np.arange(n)
    t = canvas.double().numpy()[:, ys, xs]  # (3, n)
    image = canvas.double().numpy()
    lam = 1.0 / decay**2
    diagonal = np.full(n, lam)
    rhs = lam * t
    rows, cols = [], []
    for dy, dx in NEIGHBOURS:
        qy, qx = ys + dy, xs + dx
        if wrap:
            qy, qx = qy % height, qx % width
        inside = (qy >= 0) & (qy < height) & (qx >= 0) & (qx < width)
        qy_c, qx_c = np.clip(qy, 0, height - 1), np.clip(qx, 0, width - 1)
        q_synth = inside & synth_np[qy_c, qx_c]
        q_known = inside & known_np[qy_c, qx_c]
        diagonal += q_synth | q_known
        # Both synthesized: keep the texture's gradient.
        p = np.nonzero(q_synth)[0]
        rows.append(p)
        cols.append(index[qy[p], qx[p]])
        rhs[:, p] += t[:, p] - image[:, qy[p], qx[p]]
        # Across the seam: the known value plus the known side's gradient, continued.
        p = np.nonzero(q_known)[0]
        ky, kx = qy[p], qx[p]
        by, bx = ky + dy, kx + dx  # the known pixel beyond q, away from p
        if wrap:
            by, bx = by % height, bx % width
        beyond = (by >= 0) & (by < height) & (bx >= 0) & (bx < width)
        beyond[beyond] = known_np[by[beyond], bx[beyond]]
        k = image[:, ky, kx]
        guidance = np.zeros_like(k)
        guidance[:, beyond] = k[:, beyond] - image[:, by[beyond], bx[beyond]]
        rhs[:, p] += k + guidance
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    matrix = csc_matrix((np.concatenate([diagonal, -np.ones(len(rows))]),
                         (np.concatenate([np.arange(n), rows]), np.concatenate([np.arange(n), cols]))),
                        shape=(n, n))
    solved = splu(matrix).solve(rhs.T).T  # one factorization, three channels
    out = canvas.clone()
    out[:, ys, xs] = torch.from_numpy(solved).float().clamp(0, 1)
    return out
