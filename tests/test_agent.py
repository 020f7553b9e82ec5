"""The agent's one re-planning rule (next_plan) and goal-into-theta (ControlModel.theta_with_goal)."""

import numpy as np
import pytest

from oip_drake.agent import (
    AGENT_SOLVER_OPTIONS,
    AgentPlan,
    AgentPlanError,
    next_plan,
    simulate_agent,
    step_agent,
)
from oip_drake.models import get_model
from oip_drake.ocp import NewtonOCPSolver

DT, HORIZON = 0.15, 12


@pytest.fixture(scope="module")
def point_mass():
    model = get_model("point-mass")
    return model, NewtonOCPSolver(model, DT, AGENT_SOLVER_OPTIONS)


def test_theta_with_goal_replaces_the_goal_block_of_a_copy(point_mass):
    model, _ = point_mass
    theta = model.default_theta()
    before = theta.copy()
    goal = np.arange(model.goal_size, dtype=float) + 7.0
    out = model.theta_with_goal(theta, goal)
    np.testing.assert_array_equal(theta, before)
    np.testing.assert_array_equal(out[model.parameter_layout.goal_slice], goal)
    np.testing.assert_array_equal(
        out[model.parameter_layout.non_goal_mask], theta[model.parameter_layout.non_goal_mask]
    )


def test_next_plan_replans_at_a_goal_and_carries_the_plan_on_otherwise(point_mass):
    model, solver = point_mass
    theta, state = model.default_theta(), model.default_initial_state()
    with pytest.raises(ValueError, match="no plan"):
        next_plan(solver, theta, HORIZON, 0, state, None)
    first = next_plan(solver, theta, HORIZON, 0, state, model.goal_from_position((1.0, 2.0)))
    assert (first.step, first.plan_start, first.controls.shape[0]) == (0, 0, HORIZON)
    carried = next_plan(solver, theta, HORIZON, 1, None, None, first)
    assert (carried.step, carried.plan_start) == (1, 0) and carried.controls is first.controls
    np.testing.assert_array_equal(carried.control(), first.controls[1])
    # A switch at the final time or later does not re-plan; past its plan the agent has no control.
    late = next_plan(solver, theta, HORIZON, HORIZON, state, model.goal_from_position((3.0, 3.0)), carried)
    assert late.plan_start == 0 and late.control() is None
    # A warm start from the rest of the plan reaches the same optimum as a cold one.
    state = step_agent(solver, theta, step_agent(solver, theta, state, first), carried)
    goal = model.goal_from_position((-1.0, 0.5))
    cold = next_plan(solver, theta, HORIZON, 2, state, goal, carried)
    warm = next_plan(solver, theta, HORIZON, 2, state, goal, carried, warm_start=True)
    assert cold.plan_start == warm.plan_start == 2 and cold.controls.shape[0] == HORIZON - 2
    np.testing.assert_allclose(warm.controls, cold.controls, atol=1e-6)


def test_simulate_agent_follows_its_plans(point_mass):
    model, solver = point_mass
    theta = model.default_theta()
    schedule = [(0, (1.0, 2.0)), (5, (-1.0, 0.5))]
    states, inputs = simulate_agent(model, DT, HORIZON, theta, schedule)
    first = next_plan(solver, theta, HORIZON, 0, states[0], model.goal_from_position((1.0, 2.0)))
    np.testing.assert_array_equal(inputs[:5], first.controls[:5])
    second = next_plan(solver, theta, HORIZON, 5, states[5], model.goal_from_position((-1.0, 0.5)), first)
    np.testing.assert_array_equal(inputs[5:], second.controls)
    plan = AgentPlan(HORIZON - 1, 5, second.controls, second.goal)
    np.testing.assert_array_equal(step_agent(solver, theta, states[-2], plan), states[-1])


def test_an_agent_whose_plan_does_not_converge_raises_instead_of_playing_it():
    """The agent used to follow an unsolved plan: quadrotor-hardware over a horizon beyond the
    15 s over which its cost is bounded below flew to 1e6 m, and the run reported only skipped
    updates. The error names the step, the horizon and the likely cause."""
    model = get_model("quadrotor-hardware")
    strong_repulsion = model.default_theta()
    strong_repulsion[list(model.parameter_layout.labels).index("w_d")] = 5.0  # unbounded within 3 s
    with pytest.raises(
        AgentPlanError, match=r"plan at step 0 \(30 steps of 0.1 s.*did not converge"
    ) as error:
        simulate_agent(model, 0.1, 30, strong_repulsion, [(0, (2.5, 1.5, 0.6))])
    message = str(error.value)
    assert "a cost that is unbounded below over this horizon" in message
    assert "goal (2.5, 1.5, 0.6))" in message and "\n" not in message  # the position, on one line
    # Beyond the model's known limit the message says so (16 s here; 15 s converges).
    with pytest.raises(AgentPlanError, match="bounded below only over horizons up to about 15 s"):
        simulate_agent(model, 0.15, 106, model.default_theta(), [(0, (2.5, 1.5, 0.6))])
    states, _ = simulate_agent(model, 0.15, 100, model.default_theta(), [(0, (2.5, 1.5, 0.6))])
    assert np.abs(states[-1, :3] - (2.5, 1.5, 0.6)).max() < 0.05


def test_a_goal_schedule_out_of_order_or_without_a_start_goal_says_so(point_mass):
    from oip_drake.agent import normalise_goal_schedule

    model, _ = point_mass
    with pytest.raises(ValueError, match=r"strictly increasing steps from 0, got \[20, 0\]"):
        normalise_goal_schedule(model, [(20, (1.0, 1.0)), (0, (0.0, 0.0))])
    with pytest.raises(
        ValueError, match=r"a first entry at step 0 \(the goal the agent starts with\), got steps \[5\]"
    ):
        normalise_goal_schedule(model, [(5, (1.0, 1.0))])
    with pytest.raises(ValueError, match=r"got steps \[\]"):
        normalise_goal_schedule(model, [])


def test_theta_with_goal_given_only_the_position_points_to_goal_from_position(point_mass):
    model, _ = point_mass
    with pytest.raises(
        ValueError, match=r"full goal vector \(4 numbers\), got its 2 position entries; goal_from_position"
    ):
        model.theta_with_goal(model.default_theta(), (1.0, 2.0))
    full = model.theta_with_goal(model.default_theta(), model.goal_from_position((1.0, 2.0)))
    np.testing.assert_array_equal(full[model.parameter_layout.goal_slice][:2], (1.0, 2.0))
