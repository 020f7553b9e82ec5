"""The observed agent: plans an optimal trajectory to its goal and re-plans when the goal switches.

This is the framework-free truth model; :class:`oip_drake.systems.agent.GoalSwitchingAgent` wraps
it as a Drake system. At step 0 and at each switch the agent solves its OCP, with the true theta
and the new goal, from its current state over the remaining horizon to the final time T.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions, OCPSolution

#: The agent plans with a tight tolerance: its trajectory is the ground truth.
AGENT_SOLVER_OPTIONS = NewtonOptions(gradient_tolerance=1e-10, max_iterations=300)


def normalise_goal_schedule(model: ControlModel, schedule: Sequence) -> list[tuple[int, np.ndarray]]:
    """[(step, goal), ...] sorted, each goal expanded to the full goal vector of ``model``.

    ``schedule`` is a sequence of (step, goal); the first step must be 0 and steps must
    increase. A goal may be given by its position entries only (e.g. 3 numbers for the
    quadrotor). Raises ValueError naming the entry.
    """
    entries = []
    for position, entry in enumerate(schedule):
        step, goal = entry
        if not (isinstance(step, (int, np.integer)) and not isinstance(step, bool) and step >= 0):
            raise ValueError(f"goal_schedule[{position}].step: expected an integer >= 0, got {step!r}")
        goal = np.array(goal, dtype=float).reshape(-1)
        if goal.shape[0] == len(model.goal_position_indices) and goal.shape[0] != model.goal_size:
            goal = model.goal_from_position(goal)
        if goal.shape[0] != model.goal_size:
            raise ValueError(
                f"goal_schedule[{position}].goal: expected {len(model.goal_position_indices)} or "
                f"{model.goal_size} numbers, got {goal.shape[0]}"
            )
        if not np.all(np.isfinite(goal)):
            raise ValueError(f"goal_schedule[{position}].goal: expected finite numbers")
        entries.append((int(step), goal))
    if not entries or entries[0][0] != 0:
        raise ValueError("goal_schedule: expected a first entry at step 0")
    steps = [step for step, _ in entries]
    if steps != sorted(set(steps)):
        raise ValueError(f"goal_schedule: expected strictly increasing steps, got {steps}")
    return entries


def goal_at(schedule: list[tuple[int, np.ndarray]], step: int) -> np.ndarray:
    """The goal in force at ``step`` in a normalised ``schedule`` (see :func:`normalise_goal_schedule`)."""
    current = schedule[0][1]
    for switch_step, goal in schedule:
        if switch_step <= step:
            current = goal
    return current


def plan(
    solver: NewtonOCPSolver, true_theta: np.ndarray, goal: np.ndarray, state: np.ndarray, remaining: int
) -> OCPSolution:
    """The agent's optimal plan from ``state`` over ``remaining`` steps to ``goal``, solved by
    ``solver`` with ``true_theta`` (its goal block replaced by ``goal``)."""
    theta = np.array(true_theta, dtype=float)
    theta[solver.model.parameter_layout.goal_slice] = goal
    return solver.solve(theta, state, remaining)


def simulate_agent(
    model: ControlModel,
    dt: float,
    horizon: int,
    true_theta: np.ndarray,
    goal_schedule: Sequence,
    initial_state: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The agent's true states (T + 1, n) and inputs (T, m) over the whole horizon, without Drake.

    Args:
        model: the agent's model.
        dt: the sample period (s).
        horizon: T, the final time in steps.
        true_theta: the agent's true theta (its goal block is ignored).
        goal_schedule: (step, goal) pairs as for :func:`normalise_goal_schedule`; the agent
            re-plans from its current state at each switch.
        initial_state: the start state; None for the model's default.
    """
    schedule = normalise_goal_schedule(model, goal_schedule)
    solver = NewtonOCPSolver(model, dt, AGENT_SOLVER_OPTIONS)
    state = model.default_initial_state() if initial_state is None else np.array(initial_state, dtype=float)
    states = [state]
    inputs = []
    switches = {step: goal for step, goal in schedule if step < horizon}
    current_plan = None
    plan_start = 0
    for k in range(horizon):
        if k in switches:
            current_plan = plan(solver, true_theta, switches[k], state, horizon - k)
            plan_start = k
        u = current_plan.controls[k - plan_start]
        state = solver.derivatives.step(state, u, _theta_with_goal(model, true_theta, goal_at(schedule, k)))
        inputs.append(u)
        states.append(state)
    return np.array(states), np.array(inputs)


def _theta_with_goal(model: ControlModel, theta: np.ndarray, goal: np.ndarray) -> np.ndarray:
    out = np.array(theta, dtype=float)
    out[model.parameter_layout.goal_slice] = goal
    return out
