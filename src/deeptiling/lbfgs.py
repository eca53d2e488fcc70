"""L-BFGS (Nocedal 1980, "Updating quasi-Newton matrices with limited storage"; Liu and Nocedal 1989) with a
strong-Wolfe line search, on one tensor.

The iteration is torch.optim.LBFGS's, step for step (`tests/test_lbfgs.py` checks that both visit the same
points): the two-loop recursion over the last `history` pairs, the initial Hessian scale y's / y'y, a first
step of min(1, 1 / |g|_1) * `step` and then `step`, and torch's own line search. It is written out because
constructing any torch.optim optimizer imports torch._dynamo: measured here 1.1 s and 150 MB of resident
memory in every process, about 3 reference evaluations and an eighth of an extend's peak memory
(docs/benchmarks.md, "The optimizer's import").
"""

from __future__ import annotations

from typing import Callable

from torch import Tensor
# torch's strong-Wolfe line search (Nocedal and Wright, "Numerical Optimization", algorithms 3.5 and 3.6), the
# one torch.optim.LBFGS runs; a plain function that imports nothing more.
from torch.optim.lbfgs import _strong_wolfe

# (point, iteration) -> (loss, gradient) at the point, which has the starting point's shape. The iteration is
# 0 for the first evaluation, then the number of the iteration whose line search asks for it.
Evaluate = Callable[[Tensor, int], tuple[float, Tensor]]


def two_loop(gradient: Tensor, steps: list[Tensor], changes: list[Tensor], rho: list[Tensor],
             scale: float | Tensor) -> Tensor:
    """The L-BFGS direction -H g (Nocedal and Wright, algorithm 7.4): H the inverse Hessian approximation from
    the pairs s_i = `steps`, y_i = `changes` (oldest first), rho_i = 1 / y_i's_i, and H0 = `scale` I."""
    q = gradient.neg()
    alpha = [None] * len(steps)
    for i in range(len(steps) - 1, -1, -1):
        alpha[i] = steps[i].dot(q) * rho[i]
        q.add_(changes[i], alpha=-alpha[i])
    r = q.mul(scale)
    for i in range(len(steps)):
        beta = changes[i].dot(r) * rho[i]
        r.add_(steps[i], alpha=alpha[i] - beta)
    return r


def minimize(evaluate: Evaluate, start: Tensor, iterations: int, history: int, step: float = 1.0,
             max_evaluations: int | None = None) -> Tensor:
    """Minimize from `start` for `iterations` iterations, or until `max_evaluations` evaluations (default
    iterations * 5 // 4, torch's), a zero gradient or a zero step; returns the last point reached."""
    shape, x = start.shape, start.detach().flatten()
    limit = iterations * 5 // 4 if max_evaluations is None else max_evaluations
    iteration = 0

    def at(point: Tensor) -> tuple[float, Tensor]:
        loss, gradient = evaluate(point.view(shape), iteration)
        return loss, gradient.flatten()

    loss, gradient = at(x)
    evaluations = 1
    steps: list[Tensor] = []  # s_i, x_(i+1) - x_i
    changes: list[Tensor] = []  # y_i, g_(i+1) - g_i
    rho: list[Tensor] = []
    scale: float | Tensor = 1.0
    direction = previous = length = None
    for iteration in range(1, iterations + 1):
        if not bool(gradient.abs().max() > 0):
            break
        if iteration == 1:
            direction = gradient.neg()
        else:
            change, taken = gradient.sub(previous), direction.mul(length)
            curvature = change.dot(taken)
            if curvature > 1e-10:  # else the pair would make H indefinite: it is skipped
                if len(steps) == history:
                    del steps[0], changes[0], rho[0]
                steps.append(taken)
                changes.append(change)
                rho.append(1.0 / curvature)
                scale = curvature / change.dot(change)
            direction = two_loop(gradient, steps, changes, rho, scale)
        previous = gradient
        length = min(1.0, 1.0 / gradient.abs().sum()) * step if iteration == 1 else step
        slope = gradient.dot(direction)
        if slope > 0:  # not a descent direction
            break
        loss, gradient, length, used = _strong_wolfe(lambda p, t, d: at(p.add(d, alpha=t)), x, length, direction,
                                                     loss, gradient, slope, max_ls=limit - evaluations)
        x = x.add(direction, alpha=length)
        evaluations += used
        if evaluations >= limit or not bool(direction.mul(length).abs().max() > 0):
            break
    return x.view(shape)
