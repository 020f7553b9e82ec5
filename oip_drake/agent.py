"""The observed agent: plans an optimal trajectory to its goal and re-plans when the goal switches.

This is the framework-free truth model; :class:`oip_drake.systems.agent.GoalSwitchingAgent` wraps
it as a Drake system. At step 0 and at each switch the agent solves its OCP, with the true theta
and the new goal, from its current state over the remaining horizon to the final time T
(:func:`next_plan`, the one re-planning rule of both).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions, OCPSolution

#: The agent plans with a tight tolerance: its trajectory is the ground truth. It keeps the
#: solver settings with which every recorded and simulated trajectory of the tests and studies
#: was made ("hold" cold state guess, no short-step rule; its plans converge to 1e-10 either way).
AGENT_SOLVER_OPTIONS = NewtonOptions(
    gradient_tolerance=1e-10, max_iterations=300, cold_state_guess="hold", short_step=0.0
)


class AgentPlanError(ValueError):
    """The agent's OCP did not converge: it has no optimal plan to act on (a ValueError, since
    the cause is nearly always the scenario: a horizon over which the cost is unbounded below,
    a goal out of reach)."""


def normalise_goal_schedule(model: ControlModel, schedule: Sequence) -> list[tuple[int, np.ndarray]]:
    """[(step, goal), ...] sorted, each goal expanded to the full goal vector of ``model``.

    ``schedule`` is a sequence of (step, goal); the first step must be 0 and steps must
    increase. A goal may be given by its position entries only (e.g. 3 numbers for the
    quadrotor). Raises ValueError naming the entry.
    """
    entries = []
    for position, entry in enumerate(schedule):
        try:
            step, goal = entry
        except (TypeError, ValueError):
            raise ValueError(
                f"goal_schedule[{position}]: expected a (step, goal) pair, got {entry!r}"
            ) from None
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
    steps = [step for step, _ in entries]
    if steps and steps != sorted(set(steps)):
        raise ValueError(f"goal_schedule: expected strictly increasing steps from 0, got {steps}")
    if not entries or entries[0][0] != 0:
        raise ValueError(
            f"goal_schedule: expected a first entry at step 0 (the goal the agent starts with), "
            f"got steps {steps}"
        )
    return entries


def switch_goal(schedule: list[tuple[int, np.ndarray]], step: int) -> np.ndarray | None:
    """The goal a normalised ``schedule`` (see :func:`normalise_goal_schedule`) switches to at
    ``step``, or None when no entry is at ``step``."""
    for switch_step, goal in schedule:
        if switch_step == step:
            return goal
    return None


def goal_in_force(schedule: list[tuple[int, np.ndarray]], step: int) -> np.ndarray:
    """The goal of a normalised ``schedule`` in force at ``step``: that of its last entry at or
    before ``step`` (the first entry's before it)."""
    goal = schedule[0][1]
    for switch_step, entry in schedule:
        if switch_step <= step:
            goal = entry
    return goal


@dataclass(frozen=True)
class AgentPlan:
    """The agent's run-time state at ``step``: the plan in force, made at ``plan_start``, and its goal.

    Args:
        step: the current step k.
        plan_start: the step at which the plan in force was made.
        controls: that plan's controls (T - plan_start, m), from ``plan_start`` on.
        goal: the full goal vector the plan heads for.
        made_with: in the Drake system, the Context's true theta and goal schedule when the plan
            was made or last carried on (an initialization keeps the plan only while they hold);
            None elsewhere.
    """

    step: int
    plan_start: int
    controls: np.ndarray
    goal: np.ndarray
    made_with: tuple | None = None

    def control(self) -> np.ndarray | None:
        """The plan's control at ``step``, or None outside the plan."""
        index = self.step - self.plan_start
        return self.controls[index] if 0 <= index < self.controls.shape[0] else None


def plan(
    solver: NewtonOCPSolver,
    true_theta: np.ndarray,
    goal: np.ndarray,
    state: np.ndarray,
    remaining: int,
    initial_controls: np.ndarray | None = None,
) -> OCPSolution:
    """The agent's optimal plan from ``state`` over ``remaining`` steps to ``goal``, solved by
    ``solver`` with ``true_theta`` (its goal block replaced by ``goal``), from ``initial_controls``
    (None: the solver's cold start)."""
    theta = solver.model.theta_with_goal(true_theta, goal)
    return solver.solve(theta, state, remaining, initial_controls=initial_controls)


def next_plan(
    solver: NewtonOCPSolver,
    true_theta: np.ndarray,
    horizon: int,
    step: int,
    state: np.ndarray,
    goal: np.ndarray | None,
    current: AgentPlan | None = None,
    warm_start: bool = False,
) -> AgentPlan:
    """The agent's plan at ``step``: its one re-planning rule, for the numpy loops and the Drake system.

    When ``goal`` is given (the goal switches at ``step``, or step 0) and ``step`` < ``horizon``,
    the agent plans anew from its ``state`` over the remaining T - step steps to the final time;
    otherwise it keeps the ``current`` plan, one step on.

    Args:
        solver: the agent's OCP solver.
        true_theta: the agent's true theta (its goal block is replaced by ``goal``).
        horizon: T, the final time in steps.
        step: the step k the plan is for.
        state: the agent's state x[k].
        goal: the full goal vector the agent switches to at ``step``, or None.
        current: the plan in force at the previous step (None at step 0).
        warm_start: start the solver from the rest of ``current``'s controls (default: cold).
    """
    if goal is None or step >= horizon:
        if current is None:
            raise ValueError(f"step {step}: the agent has no plan and no goal to plan to")
        return AgentPlan(step, current.plan_start, current.controls, current.goal)
    initial = current.controls[step - current.plan_start :] if warm_start and current is not None else None
    remaining = horizon - step
    solution = plan(solver, true_theta, goal, state, remaining, initial_controls=initial)
    if not solution.converged:
        model = solver.model
        cause = (
            f"{model.name}'s cost is bounded below only over horizons up to about "
            f"{model.max_horizon_seconds:g} s: try a shorter horizon"
            if model.exceeds_max_horizon(remaining, solver.dt)
            else "possibly a cost that is unbounded below over this horizon (try a shorter one) or a "
            "goal out of reach"
        )
        position = np.asarray(goal, dtype=float)[list(model.goal_position_indices)]
        position = position if position.size else np.asarray(goal, dtype=float)
        raise AgentPlanError(
            f"the agent's plan at step {step} ({remaining} steps of {solver.dt:g} s to the final time, goal "
            f"({', '.join(f'{value:.4g}' for value in position)})) did not converge "
            f"({solution.message or 'no reason given'}, {solution.iterations} iterations), so the agent "
            f"has no optimal plan to follow; {cause}"
        )
    return AgentPlan(step, step, solution.controls, goal)


def step_agent(solver: NewtonOCPSolver, true_theta: np.ndarray, state: np.ndarray, current: AgentPlan):
    """The agent's next state x[k + 1] from ``state`` x[k] under the control of the ``current`` plan
    at its step k, with the dynamics of ``true_theta`` (and the plan's goal), by ``solver``'s model."""
    return solver.derivatives.step(
        state, current.control(), solver.model.theta_with_goal(true_theta, current.goal)
    )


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
            re-plans from its current state at each switch (:func:`next_plan`).
        initial_state: the start state; None for the model's default.
    """
    schedule = normalise_goal_schedule(model, goal_schedule)
    solver = NewtonOCPSolver(model, dt, AGENT_SOLVER_OPTIONS)
    state = model.default_initial_state() if initial_state is None else np.array(initial_state, dtype=float)
    states = [state]
    inputs = []
    current = None
    for k in range(horizon):
        current = next_plan(solver, true_theta, horizon, k, state, switch_goal(schedule, k), current)
        inputs.append(current.control())
        state = step_agent(solver, true_theta, state, current)
        states.append(state)
    return np.array(states), np.array(inputs)
