"""deeptiling.lbfgs: the same iteration as torch.optim.LBFGS, without importing torch._dynamo."""

from __future__ import annotations

import pytest
import torch

from conftest import imported_by_an_extend
from deeptiling.lbfgs import minimize, two_loop


def rosenbrock(x: torch.Tensor) -> torch.Tensor:
    """Non-convex, with a curved valley: the line search brackets and zooms."""
    return (100 * (x[1:] - x[:-1] ** 2) ** 2 + (1 - x[:-1]) ** 2).sum()


def recorder(function, points: list, iterations: list):
    def evaluate(x: torch.Tensor, iteration: int) -> tuple[float, torch.Tensor]:
        x = x.detach().requires_grad_(True)
        loss = function(x)
        (gradient,) = torch.autograd.grad(loss, x)
        points.append(x.detach().clone())
        iterations.append(iteration)
        return float(loss.detach()), gradient
    return evaluate


def torch_lbfgs(function, start: torch.Tensor, iterations: int, history: int, step: float = 1.0):
    """The points torch.optim.LBFGS evaluates, and the iteration its state says at each."""
    param = start.clone().requires_grad_(True)
    optimizer = torch.optim.LBFGS([param], lr=step, max_iter=iterations, history_size=history,
                                  line_search_fn="strong_wolfe", tolerance_grad=0.0, tolerance_change=0.0)
    points, numbers = [], []

    def closure():
        optimizer.zero_grad()
        loss = function(param)
        loss.backward()
        points.append(param.detach().clone())
        numbers.append(optimizer.state[param].get("n_iter", 0))
        return loss

    optimizer.step(closure)
    return points, numbers


@pytest.mark.parametrize("history, step", [(3, 1.0), (50, 1.0), (5, 0.5)])
def test_visits_exactly_the_points_torch_does(history, step):
    start = torch.linspace(-1.2, 1.0, 12, dtype=torch.float64).view(3, 4)  # any shape: kept as given
    expected, expected_iterations = torch_lbfgs(rosenbrock, start, 30, history, step)
    points, numbers = [], []
    last = minimize(recorder(rosenbrock, points, numbers), start, 30, history, step)
    assert len(points) == len(expected) > 30  # the line search evaluated more than once somewhere
    assert all(torch.equal(a, b) for a, b in zip(points, expected))
    assert numbers == expected_iterations
    assert last.shape == start.shape
    assert rosenbrock(last) < 0.01 * rosenbrock(start)


def test_float32_as_synthesis_runs_it():
    start = torch.rand(3, 40, generator=torch.Generator().manual_seed(1))
    target = torch.rand(3, 40, generator=torch.Generator().manual_seed(2))

    def function(x):
        return ((x - target) ** 2).sum() + 0.1 * (x ** 4).sum()

    expected, _ = torch_lbfgs(function, start, 12, 50)
    points = []
    minimize(recorder(function, points, []), start, 12, 50)
    assert len(points) == len(expected)
    assert all(torch.equal(a, b) for a, b in zip(points, expected))


def test_stops_at_the_evaluation_limit():
    points = []
    minimize(recorder(rosenbrock, points, []), torch.zeros(6, dtype=torch.float64), 100, 10, max_evaluations=7)
    assert len(points) == 7
    points.clear()
    minimize(recorder(rosenbrock, points, []), torch.zeros(6, dtype=torch.float64), 8, 10)
    assert len(points) <= 8 * 5 // 4


def test_a_zero_gradient_ends_at_once():
    points = []
    start = torch.ones(5, dtype=torch.float64)  # Rosenbrock's minimum
    assert torch.equal(minimize(recorder(rosenbrock, points, []), start, 10, 5), start)
    assert len(points) == 1


def test_two_loop_meets_the_secant_condition_and_inverts_a_quadratic():
    a = torch.tensor([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]], dtype=torch.float64)

    def direction(steps, g):
        changes = [a @ s for s in steps]  # f = x'Ax/2: y = A s
        return two_loop(g, steps, changes, [1.0 / y.dot(s) for s, y in zip(steps, changes)], 0.7)

    # any pairs: H y = s for the newest one, so the direction for g = y_newest is -s_newest
    steps = [torch.tensor(v, dtype=torch.float64) for v in ([1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0])]
    assert torch.allclose(direction(steps, a @ steps[-1]), -steps[-1])
    # pairs along n A-conjugate directions: H is A^-1 exactly, whatever H0
    conjugate = []
    for s in steps:
        conjugate.append(s - sum((c @ a @ s) / (c @ a @ c) * c for c in conjugate))
    g = torch.tensor([1.0, -2.0, 0.5], dtype=torch.float64)
    assert torch.allclose(direction(conjugate, g), -torch.linalg.solve(a, g))


def test_does_not_import_torch_dynamo():
    # The reason it exists: every torch.optim optimizer imports torch._dynamo when constructed (1.1 s, 150 MB).
    assert not imported_by_an_extend("torch._dynamo")
