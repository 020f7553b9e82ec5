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
