"""Shared fixtures: models, and the agent trajectories of the reference scenarios (computed once)."""

from __future__ import annotations

import os

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
os.environ.setdefault("MPLBACKEND", "Agg")

from oip_drake.agent import simulate_agent
from oip_drake.models import get_model

R2_SCHEDULE = [(0, (2, 10, 1)), (20, (10, 5, 1)), (60, (10, 10, 1))]
R3_SCHEDULE = [(0, (2, 10, 1)), (50, (10, 8, 1)), (80, (0, 5, 1))]


@pytest.fixture(scope="session")
def quadrotor():
    return get_model("quadrotor")


@pytest.fixture(scope="session")
def point_mass():
    return get_model("point-mass")


@pytest.fixture(scope="session")
def r2_states(quadrotor):
    states, _ = simulate_agent(quadrotor, 0.15, 100, quadrotor.default_theta(), R2_SCHEDULE)
    return states


@pytest.fixture(scope="session")
def r3_states(quadrotor):
    states, _ = simulate_agent(quadrotor, 0.15, 120, quadrotor.default_theta(), R3_SCHEDULE)
    return states


def default_guess(model):
    theta = model.default_theta().copy()
    theta[model.parameter_layout.goal_slice] = model.default_goal_guess()
    return theta


def wide_mass_prior(model, relative_floor):
    """The default filter settings with ``relative_floor`` and a wide prior (1e-2) on the mass,
    so that the filter moves the mass far within a few updates (the relative-floor tests)."""
    from dataclasses import replace

    from oip_drake.estimator import FilterSettings

    settings = FilterSettings.from_scalars(model, relative_floor=relative_floor)
    mass = model.parameter_layout.labels.index("mass")
    P0 = settings.initial_covariance.copy()
    P0[mass, mass] = 1e-2
    return replace(settings, initial_covariance=P0)


def goal_errors(model, reports, schedule):
    """err13 and err3 of each report against the goal in force at its step."""
    full_schedule = [(step, model.goal_from_position(goal)) for step, goal in schedule]
    positions = list(model.goal_position_indices)
    err_full, err_position = [], []
    for report in reports:
        goal = [g for step, g in full_schedule if step <= report.step][-1]
        difference = report.goal - goal
        err_full.append(float(difference @ difference))
        err_position.append(float(difference[positions] @ difference[positions]))
    return np.array(err_full), np.array(err_position)


def assert_symbolic_matches_autodiff(compiled, autodiff, x, u, lam, theta, atol=1e-10):
    """Every stage and final derivative of ``compiled`` equals the AutoDiffXd one at the points."""
    first = compiled.first_order(x, u, theta)
    H_xx, H_xu, H_uu = compiled.hessians(x, u, lam, theta)
    E, H_xtheta, H_utheta = compiled.parameter_terms(x, u, lam, theta)
    for k in range(x.shape[0]):
        reference = autodiff.stage(x[k], u[k], lam[k], theta)
        ours = dict(
            step=compiled.step(x[k], u[k], theta), F=first.F[k], G=first.G[k], E=E[k],
            l_x=first.l_x[k], l_u=first.l_u[k], H_xx=H_xx[k], H_xu=H_xu[k], H_uu=H_uu[k],
            H_xtheta=H_xtheta[k], H_utheta=H_utheta[k],
        )  # fmt: skip
        for key, value in ours.items():
            np.testing.assert_allclose(value, reference[key], rtol=0, atol=atol, err_msg=key)
    h, h_x, h_xx, h_xtheta = compiled.final(x[0], theta)
    reference = autodiff.final(x[0], theta)
    assert abs(h - reference["h"]) <= atol
    np.testing.assert_allclose(h_x, reference["h_x"], atol=atol)
    np.testing.assert_allclose(h_xx, reference["h_xx"], atol=atol)
    np.testing.assert_allclose(h_xtheta, reference["h_xtheta"], atol=atol)
