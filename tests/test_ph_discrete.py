"""The structure-preserving discrete-gradient step: the discrete dissipation inequality at every
dt for arbitrary parameters, its residual, consistency with eq. (Controller), its IFT gradient, and
that forward Euler violates the inequality at large dt."""

import warnings

import pytest
import torch
from ph_helpers import HAMS, random_controller, random_signals

from ph_policy.discrete import discrete_gradient_step

DTS = [0.01, 0.1, 0.5, 1.0]


def _discrete_balance(ctrl, xi, y, dt, method):
    xi1, u = ctrl.step(xi, y, dt, method=method)
    lhs = ctrl.hamiltonian(xi1) - ctrl.hamiltonian(xi)
    rhs = dt * ((u * y).sum((-1, -2)) - ctrl.epsilon * (u * u).sum((-1, -2)))
    return xi1, u, lhs, rhs


CASES = [("logcosh", 1.0), ("logcosh", 10.0), ("logcosh_amplitude", 1.0)]
CASES += [("quadratic", 1.0), ("quadratic", 10.0)]
CASES += [("mlp", None)]  # non-convex H: its default initialisation (see the docs on folds)


@pytest.mark.parametrize(("ham", "scale"), CASES)
@pytest.mark.parametrize("dt", DTS)
def test_discrete_dissipation_inequality(ham, scale, dt):
    for seed in range(2):
        ctrl = random_controller("er8", ham, seed=seed, scale=scale)
        xi, y = random_signals(ctrl, seed=seed, batch=(4,), scale=3.0)
        with torch.no_grad():
            xi1, u, lhs, rhs = _discrete_balance(ctrl, xi, y, dt, "discrete_gradient")
        info = ctrl.step_info
        assert info["converged"], info["max_residual"]
        assert info["residual"].shape == (4, ctrl.n_agents)
        assert torch.all(info["residual"] <= info["threshold"])
        # the inequality holds up to |gbar . F| (tiny) and rounding of H
        tol = 1e-8 * (1 + ctrl.hamiltonian(xi).abs() + rhs.abs())
        assert torch.all(lhs <= rhs + tol), (lhs - rhs).max()


def test_forward_euler_violates_the_inequality_at_large_dt():
    ctrl = random_controller("er8", "logcosh", seed=0, scale=1.0)
    xi, y = random_signals(ctrl, seed=0, batch=(64,), scale=3.0)
    with torch.no_grad():
        *_, lhs_e, rhs_e = _discrete_balance(ctrl, xi, y, 1.0, "euler")
        *_, lhs_d, rhs_d = _discrete_balance(ctrl, xi, y, 1.0, "discrete_gradient")
    assert (lhs_e > rhs_e).float().mean() > 0.5  # Euler: violated on most samples
    assert torch.all(lhs_d <= rhs_d + 1e-8 * (1 + rhs_d.abs()))


@pytest.mark.parametrize("ham", HAMS)
def test_consistent_with_continuous_time(ham):
    """The step error against forward Euler shrinks like dt^2 (both are first order)."""
    ctrl = random_controller("cycle6", ham, seed=1, scale=None if ham == "mlp" else 1.0)
    xi, y = random_signals(ctrl, seed=1)
    errs, errs_u = [], []
    with torch.no_grad():
        for dt in (1e-2, 1e-3):
            a, ua = ctrl.step(xi, y, dt, method="discrete_gradient")
            b, ub = ctrl.step(xi, y, dt, method="euler")
            errs.append((a - b).abs().max().item())
            errs_u.append((ua - ub).abs().max().item())
    assert errs[1] < errs[0] / 30  # state: O(dt^2) apart
    assert errs_u[1] < errs_u[0] / 5  # output: O(dt) apart


def test_sampled_l2_bound_over_a_trajectory():
    """dt sum |u_k|^2 <= dt / eps^2 sum |y_k|^2 + (2 / eps) (H(xi_0) - H(xi_K)) at dt = 0.5."""
    ctrl = random_controller("er8", "logcosh", seed=3, scale=3.0)
    xi, _ = random_signals(ctrl, seed=3, batch=(4,))
    gen = torch.Generator().manual_seed(3)
    h0 = ctrl.hamiltonian(xi)
    uu = torch.zeros(4, dtype=torch.float64)
    yy = torch.zeros(4, dtype=torch.float64)
    dt, eps = 0.5, ctrl.epsilon
    s = ctrl.structure()
    with torch.no_grad():
        for _ in range(20):
            y = 2 * torch.randn(4, ctrl.n_agents, 1, generator=gen, dtype=torch.float64)
            xi, u = ctrl.step(xi, y, dt, method="discrete_gradient", structure=s)
            uu += dt * (u * u).sum((-1, -2))
            yy += dt * (y * y).sum((-1, -2))
    assert torch.all(uu <= yy / eps**2 + (2 / eps) * (h0 - ctrl.hamiltonian(xi)) + 1e-8)


@pytest.mark.parametrize("ham", HAMS)
def test_implicit_function_gradient_matches_finite_differences(ham):
    ctrl = random_controller("cycle6", ham, seed=2, scale=None if ham == "mlp" else 1.0)
    xi, y = random_signals(ctrl, seed=2, batch=(2,))
    params = dict(ctrl.named_parameters())
    name = "G"

    def loss_of(yv, g):
        with torch.no_grad():
            params[name].copy_(g)
        xi1, u = ctrl.step(xi, yv, 0.5, method="discrete_gradient", tol=1e-13)
        return (xi1.sin().sum() + (u * u).sum()), xi1

    g0 = params[name].detach().clone()
    yv = y.clone().requires_grad_(True)
    loss, _ = loss_of(yv, g0)
    gy, gg = torch.autograd.grad(loss, (yv, params[name]))
    gen = torch.Generator().manual_seed(0)
    for target, grad in (("y", gy), ("G", gg)):
        direction = torch.randn(grad.shape, generator=gen, dtype=torch.float64)
        h = 1e-6
        if target == "y":
            lp = loss_of(y + h * direction, g0)[0].item()
            lm = loss_of(y - h * direction, g0)[0].item()
        else:
            lp = loss_of(y, g0 + h * direction)[0].item()
            lm = loss_of(y, g0 - h * direction)[0].item()
        fd = (lp - lm) / (2 * h)
        an = (grad * direction).sum().item()
        assert abs(fd - an) <= 1e-5 * (1 + abs(fd)), (target, fd, an)
    with torch.no_grad():
        params[name].copy_(g0)


def test_float32_step_and_residual():
    from ph_policy import PortHamiltonianController

    ctrl = PortHamiltonianController(random_controller("er8").pattern.cpu().numpy(), seed=0)
    xi = torch.randn(3, ctrl.n_agents, 2)
    y = torch.randn(3, ctrl.n_agents, 1)
    xi1, u = ctrl.step(xi, y, 0.5, method="discrete_gradient")
    assert xi1.dtype == torch.float32 and u.shape == y.shape
    assert ctrl.step_info["converged"] and ctrl.step_info["tol"] == 1e-5


def test_non_convergence_is_reported():
    ctrl = random_controller("er8", "quadratic", seed=0, scale=1.0)
    xi, y = random_signals(ctrl, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctrl.step(xi, y, 1.0, method="discrete_gradient", max_iter=0, max_halvings=0)
    assert not ctrl.step_info["converged"]
    assert ctrl.step_info["max_residual"] > ctrl.step_info["tol"]
    assert any("did not converge" in str(w.message) for w in caught)


FAST_CASES = [("logcosh", 1, 0.1), ("logcosh_amplitude", 2, 1.0), ("quadratic", 2, 0.5)]
FAST_CASES += [("logcosh", 3, 0.5)]  # n = 3: the batched linalg.solve instead of Cramer's rule


@pytest.mark.parametrize(("ham", "n", "dt"), FAST_CASES)
def test_fast_step_equals_the_reference_solver(ham, n, dt):
    """Same solution (to the tolerance) and the same implicit-function gradient, for every input."""
    from ph_policy.discrete import reference_step
    from ph_policy.discrete_affine import dg_kind

    ctrl = random_controller("er8", ham, seed=4, scale=1.0, state_dim=n, input_dim=2)
    assert dg_kind(ctrl) is not None
    xi, y = random_signals(ctrl, seed=4, batch=(3,), scale=2.0)
    gen = torch.Generator().manual_seed(5)
    w_x = torch.randn(xi.shape, generator=gen, dtype=torch.float64)
    w_u = torch.randn(y.shape, generator=gen, dtype=torch.float64)
    params = [p for p in ctrl.parameters()]

    def run(step):
        xx, yy = xi.clone().requires_grad_(True), y.clone().requires_grad_(True)
        xi1, u, info = step(ctrl, xx, yy, dt, ctrl.structure(), tol=1e-12)
        loss = (w_x * xi1).sum() + (w_u * u).sum() + (xi1 * xi1).sum() + (u * u).sum()
        return xi1, u, info, torch.autograd.grad(loss, [xx, yy, *params])

    fast, ref = run(discrete_gradient_step), run(reference_step)
    assert fast[2]["converged"] and ref[2]["converged"]
    assert fast[2]["substeps"] == 1 and fast[2]["iterations"] <= ref[2]["iterations"]
    torch.testing.assert_close(fast[0], ref[0], rtol=0, atol=1e-10)
    torch.testing.assert_close(fast[1], ref[1], rtol=0, atol=1e-10)
    for a, b in zip(fast[3], ref[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-9)


def test_divided_difference_slopes_are_its_derivatives():
    """q equals the Hamiltonian's divided difference and q_z, q_z0 its partial derivatives, on
    every branch: h = 0 exactly, |h| below the series threshold, the near and the far formula."""
    from ph_policy.discrete_affine import divided_difference, quotient, slope_first
    from ph_policy.hamiltonians import log_cosh, log_cosh_divided_difference

    z0 = torch.tensor([0.3, -1.2, 2.0, 0.7, -0.4, 5.0, 0.0], dtype=torch.float64)
    z = z0 + torch.tensor([0.0, 1e-9, -3e-5, 2e-3, 0.4, -4.0, 30.0], dtype=torch.float64)
    q, q_z = divided_difference(z0, z, "logcosh")
    q_z0 = slope_first(z0, z, q, "logcosh")
    assert torch.equal(q, log_cosh_divided_difference(z0, z))
    # a solver's iterations pass log cosh(z0), formed once: the same numbers
    assert torch.equal(quotient(z0, z, "logcosh", lambda: log_cosh(z0)), q)
    h = 1e-5  # central differences of the reference quotient
    for arg, slope in ((1, q_z), (0, q_z0)):
        plus = [z0, z]
        minus = [z0, z]
        plus[arg] = plus[arg] + h
        minus[arg] = minus[arg] - h
        fd = (log_cosh_divided_difference(*plus) - log_cosh_divided_difference(*minus)) / (2 * h)
        torch.testing.assert_close(slope, fd, rtol=1e-7, atol=1e-9)
