"""The compiled Newton kernel of the discrete-gradient step: the same step as the safeguarded
solver (to its tolerance), the same bound, the same gradient; a fall-back where it does not reach
the bound; and the dissipation inequality at every step size, compiled."""

import pytest
import torch
from ph_helpers import random_controller, random_signals

from ph_policy import dg_kernel
from ph_policy.discrete import discrete_gradient_step
from ph_policy.discrete_affine import quotient, slope


@pytest.fixture
def kernel(monkeypatch):
    """The kernel on, run eagerly (the same function torch.compile compiles), reset afterwards."""
    monkeypatch.setitem(dg_kernel._STATE, "enabled", True)
    monkeypatch.setitem(dg_kernel._STATE, "fn", dg_kernel.newton_round)
    calls = {"solved": 0, "handed_over": 0}
    solve = dg_kernel.solve

    def counted(*args):
        out = solve(*args)
        calls["solved" if out is not None else "handed_over"] += 1
        return out

    monkeypatch.setattr(dg_kernel, "solve", counted)
    return calls


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_kernel_quotient_equals_the_solver_quotient_on_every_branch(dtype):
    """h = 0, |h| below the series threshold, the near and the far formula."""
    z0 = torch.tensor([0.3, -1.2, 2.0, 0.7, -0.4, 5.0, 0.0, 3.0], dtype=dtype)
    z = z0 + torch.tensor([0.0, 1e-9, -3e-5, 2e-3, 0.4, -4.0, 30.0, 0.49], dtype=dtype)
    q, q_z = dg_kernel._quotient(z0, z, dg_kernel.log_cosh(z0), "logcosh")
    ref = quotient(z0, z, "logcosh")
    eps = torch.finfo(dtype).eps
    torch.testing.assert_close(q, ref, rtol=8 * eps, atol=8 * eps)
    torch.testing.assert_close(q_z, slope(z0, z, ref, "logcosh"), rtol=64 * eps**0.75, atol=eps)


CASES = [("logcosh", None, 0.1), ("logcosh_amplitude", None, 1.0), ("quadratic", 1.0, 0.5)]
CASES += [("logcosh", None, 5.0)]  # a large step


@pytest.mark.parametrize(("ham", "scale", "dt"), CASES)
def test_kernel_gives_the_solver_step_and_gradient(kernel, ham, scale, dt):
    ctrl = random_controller("er8", ham, seed=3, scale=scale)
    xi, y = random_signals(ctrl, seed=3, batch=(3,), scale=0.5)
    gen = torch.Generator().manual_seed(7)
    w_x, w_u = (torch.randn(t.shape, generator=gen, dtype=torch.float64) for t in (xi, y))
    params = list(ctrl.parameters())

    def run():
        xx, yy = xi.clone().requires_grad_(True), y.clone().requires_grad_(True)
        xi1, u, info = discrete_gradient_step(ctrl, xx, yy, dt, ctrl.structure(), tol=1e-12)
        loss = (w_x * xi1).sum() + (w_u * u).sum() + (u * u).sum()
        return xi1, u, info, torch.autograd.grad(loss, [xx, yy, *params])

    compiled = run()
    assert kernel["solved"] == 1 and kernel["handed_over"] == 0
    dg_kernel._STATE["enabled"] = False
    eager = run()
    assert kernel["solved"] == 1  # the kernel was not asked again
    info = compiled[2]
    assert info["converged"] and torch.all(info["residual"] <= info["threshold"])
    assert info["iterations"] % dg_kernel.ROUND == 0
    torch.testing.assert_close(compiled[0], eager[0], rtol=0, atol=1e-10)
    torch.testing.assert_close(compiled[1], eager[1], rtol=0, atol=1e-10)
    for a, b in zip(compiled[3], eager[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-7, atol=1e-9)


def test_kernel_hands_an_unsolved_step_to_the_safeguarded_solver(kernel):
    """Large signals on random parameters: undamped Newton does not reach the bound, and the step
    returned is the safeguarded solver's (line search), bit for bit."""
    ctrl = random_controller("er8", "logcosh", seed=3, scale=1.0)
    xi, y = random_signals(ctrl, seed=3, batch=(3,), scale=2.0)
    with torch.no_grad():
        xi1, u, info = discrete_gradient_step(ctrl, xi, y, 0.1, ctrl.structure())
        assert kernel["handed_over"] == 1 and kernel["solved"] == 0
        dg_kernel._STATE["enabled"] = False
        ref, ref_u, _ = discrete_gradient_step(ctrl, xi, y, 0.1, ctrl.structure())
    assert info["converged"]
    assert torch.equal(xi1, ref) and torch.equal(u, ref_u)


def test_non_finite_iterates_are_handed_over(kernel):
    """A NaN state gives up the kernel at once (one round), and the solver reports it."""
    ctrl = random_controller("er8", "logcosh", seed=0)
    xi, y = random_signals(ctrl, seed=0, batch=(2,))
    xi[0, 0, 0] = float("nan")
    with torch.no_grad(), pytest.warns(RuntimeWarning, match="did not converge"):
        discrete_gradient_step(ctrl, xi, y, 0.1, ctrl.structure(), max_halvings=0)
    assert kernel["handed_over"] == 1


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.float32])
def test_compiled_kernel_keeps_the_dissipation_inequality(monkeypatch, dtype):
    """torch.compile'd (inductor): converged, within the bound, and the discrete dissipation
    inequality ``H(xi') - H(xi) <= dt (u . y - eps |u|^2)`` at every step size."""
    monkeypatch.setitem(dg_kernel._STATE, "enabled", False)
    monkeypatch.setitem(dg_kernel._STATE, "fn", None)
    dg_kernel.compile_solver(True)
    ctrl = random_controller("er8", "logcosh", seed=1, scale=1.0).to(dtype)
    xi, y = (t.to(dtype) for t in random_signals(ctrl, seed=1, batch=(16,), scale=3.0))
    with torch.no_grad():
        for dt in (0.01, 0.1, 1.0):
            xi1, u = ctrl.step(xi, y, dt, method="discrete_gradient")
            info = ctrl.step_info
            assert info["converged"] and torch.all(info["residual"] <= info["threshold"])
            lhs = ctrl.hamiltonian(xi1) - ctrl.hamiltonian(xi)
            rhs = dt * ((u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2)))
            slack = 1e-4 * (1 + ctrl.hamiltonian(xi).abs() + rhs.abs())
            assert torch.all(lhs <= rhs + slack), (lhs - rhs).max()
        dg_kernel.compile_solver(False)
        ref, _ = ctrl.step(xi, y, 1.0, method="discrete_gradient")
    torch.testing.assert_close(xi1, ref, rtol=0, atol=1e-3)
