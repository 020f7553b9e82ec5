"""Symbolic-derived derivatives against AutoDiffXd and finite differences."""

import numpy as np
import pytest
from conftest import assert_symbolic_matches_autodiff

from oip_drake.derivatives import AutoDiffDerivatives, derivatives_for
from oip_drake.models import get_model


def _random_point(model, rng, samples=5):
    x = rng.normal(size=(samples, model.state_size))
    u = rng.normal(size=(samples, model.input_size))
    lam = rng.normal(size=(samples, model.state_size))
    theta = model.default_theta() * (1 + 0.2 * rng.uniform(-1, 1, size=model.parameter_size))
    theta = theta + 0.1 * rng.normal(size=model.parameter_size)
    return x, u, lam, theta


@pytest.mark.parametrize("name", ["quadrotor", "point-mass"])
def test_symbolic_matches_autodiff(name):
    model = get_model(name)
    compiled = derivatives_for(model, 0.15)
    autodiff = AutoDiffDerivatives(model, 0.15)
    rng = np.random.default_rng(1)
    x, u, lam, theta = _random_point(model, rng)
    assert_symbolic_matches_autodiff(compiled, autodiff, x, u, lam, theta)


def test_hamiltonian_hessians_match_finite_differences_of_autodiff_gradients():
    """Independent of the symbolic layer: central differences of AutoDiffXd first derivatives."""
    model = get_model("quadrotor")
    dt = 0.15
    compiled = derivatives_for(model, dt)
    autodiff = AutoDiffDerivatives(model, dt)
    rng = np.random.default_rng(2)
    x, u, lam, theta = _random_point(model, rng, samples=1)
    x, u, lam = x[0], u[0], lam[0]

    def gradients(xv, uv, tv):
        stage = autodiff.stage(xv, uv, lam, tv)
        return stage["l_x"] + stage["F"].T @ lam, stage["l_u"] + stage["G"].T @ lam

    H_xx, H_xu, H_uu = (a[0] for a in compiled.hessians(x[None], u[None], lam[None], theta))
    _, H_xtheta, H_utheta = (a[0] for a in compiled.parameter_terms(x[None], u[None], lam[None], theta))
    h = 1e-6
    for j in range(model.state_size):
        e = np.zeros(model.state_size)
        e[j] = h
        (gx_p, _), (gx_m, _) = gradients(x + e, u, theta), gradients(x - e, u, theta)
        np.testing.assert_allclose((gx_p - gx_m) / (2 * h), H_xx[:, j], atol=1e-6)
    for j in range(model.input_size):
        e = np.zeros(model.input_size)
        e[j] = h
        (gx_p, gu_p), (gx_m, gu_m) = gradients(x, u + e, theta), gradients(x, u - e, theta)
        np.testing.assert_allclose((gx_p - gx_m) / (2 * h), H_xu[:, j], atol=1e-6)
        np.testing.assert_allclose((gu_p - gu_m) / (2 * h), H_uu[:, j], atol=1e-6)
    for j in range(model.parameter_size):
        e = np.zeros(model.parameter_size)
        e[j] = h
        (gx_p, gu_p), (gx_m, gu_m) = gradients(x, u, theta + e), gradients(x, u, theta - e)
        np.testing.assert_allclose((gx_p - gx_m) / (2 * h), H_xtheta[:, j], atol=1e-6)
        np.testing.assert_allclose((gu_p - gu_m) / (2 * h), H_utheta[:, j], atol=1e-6)


def test_quadrotor_equations_match_the_documented_model():
    """Spot values of the quadrotor model (hover, pure roll moment, attitude cost)."""
    model = get_model("quadrotor")
    theta = model.default_theta()
    p = theta[:6]
    hover = model.default_initial_state()
    xdot = model.continuous_dynamics(hover, np.full(4, 2.5), p)
    np.testing.assert_allclose(xdot, np.zeros(13), atol=1e-15)
    xdot = model.continuous_dynamics(hover, np.array([2.5, 2.0, 2.5, 3.0]), p)
    # Mx = (-f2 + f4) l / 2 = 0.2, My = 0, Mz = (f1 - f2 + f3 - f4) c = 0.
    np.testing.assert_allclose(xdot[10:13], [0.2, 0.0, 0.0], atol=1e-15)
    spinning = hover.copy()
    spinning[10:13] = [0.1, -0.2, 0.3]
    xdot = model.continuous_dynamics(spinning, np.full(4, 2.5), p)
    # q' = 1/2 Omega(w) q with q = [1, 0, 0, 0] is [0, wx, wy, wz] / 2.
    np.testing.assert_allclose(xdot[6:10], [0.0, 0.05, -0.1, 0.15], atol=1e-15)
    # A yaw of 90 degrees costs 3 - trace(Rz(90)) = 2 with w_q = 5.
    yawed = hover.copy()
    yawed[6:10] = [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)]
    assert model.final_cost(yawed, theta) == pytest.approx(5 * 2.0)
    step = model.discrete_dynamics(spinning, np.full(4, 2.5), theta, 0.15)
    np.testing.assert_allclose(step, spinning + 0.15 * xdot)


def test_derivations_are_cached_per_model_and_dt():
    model = get_model("point-mass")
    assert derivatives_for(model, 0.1) is derivatives_for(get_model("point-mass"), 0.1)
    assert derivatives_for(model, 0.1) is not derivatives_for(model, 0.2)


def test_a_class_defined_again_under_the_same_name_is_derived_afresh():
    """A notebook cell run again after an edit makes a new class with the old name and module."""
    from oip_drake.models.point_mass import PlanarPointMass

    def defined(drag_sign):
        class EditedModel(PlanarPointMass):
            def continuous_dynamics(self, x, u, p):
                mass, drag = p
                velocity = x[2:4]
                return np.concatenate([velocity, (u + drag_sign * drag * velocity) / mass])

        return EditedModel()

    before, after = defined(-1.0), defined(+1.0)
    assert (type(before).__module__, type(before).__qualname__) == (
        type(after).__module__,
        type(after).__qualname__,
    )
    x, u, theta = np.array([0.0, 0.0, 1.0, 0.0]), np.zeros(2), before.default_theta()
    for model in (before, after):
        np.testing.assert_allclose(
            derivatives_for(model, 0.1).step(x, u, theta), model.discrete_dynamics(x, u, theta, 0.1)
        )
