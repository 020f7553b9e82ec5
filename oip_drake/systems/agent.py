"""The observed agent as a Drake system: plans to its goal, re-plans at each goal switch."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from oip_drake.agent import (
    AGENT_SOLVER_OPTIONS,
    AgentPlan,
    goal_in_force,
    next_plan,
    normalise_goal_schedule,
    switch_goal,
)
from oip_drake.model import ControlModel, check_model
from oip_drake.ocp import NewtonOCPSolver
from oip_drake.systems.lifetime import weak_method
from oip_drake.validation import is_count, positive_number


class GoalSwitchingAgent(LeafSystem):
    """Outputs the thrusts of the agent's optimal plan; re-plans when its goal switches.

    At step 0 (an initialization event) and at each switch step k of ``goal_schedule`` it solves
    its OCP with the true theta and the new goal from the plant's current state over the remaining
    horizon T - k (:func:`oip_drake.agent.next_plan`). Its plan (an
    :class:`~oip_drake.agent.AgentPlan`) is abstract state in the Context. The re-planning event
    fires half a period before each sample time, once the plant has reached x[k], so that the
    plant's update at k dt already uses the new plan. An initialization at a later time (a
    Simulator initialized again mid-run, or on a Context cloned mid-run) keeps the plan when it
    is the one for that time's step and the Context's true theta and goal schedule are those it
    was made with; otherwise (and always at step 0) it plans anew at that step from the current
    state, to the goal then in force. Before the first initialization the outputs are the
    Context's: the nominal input of its true theta and the first goal of its schedule.

    The true theta and the goal schedule are numeric parameters of the Context
    (:meth:`set_true_theta`, :meth:`set_goal_schedule`; the constructor's values are the
    defaults), so one agent serves many trials. A context's schedule has as many entries as the
    constructor's. The output port of the agent's input is named after the model's input
    (``model.input_port_name``, e.g. ``thrusts``).

    Args:
        model: the agent's model.
        dt: the sample period (s).
        horizon: T, the final time in steps.
        true_theta: the agent's true theta (its goal block is replaced by the schedule's goals).
        goal_schedule: (step, goal) pairs; a goal may be its position entries only.

    .. pydrake_system::

        name: GoalSwitchingAgent
        input_ports:
        - state
        output_ports:
        - <model.input_port_name>
        - current_goal
    """

    def __init__(
        self,
        model: ControlModel,
        dt: float,
        horizon: int,
        true_theta: np.ndarray,
        goal_schedule: Sequence,
    ):
        LeafSystem.__init__(self)
        dt = positive_number(dt, "dt")
        check_model(model, dt)
        if not is_count(horizon):
            raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
        self.model = model
        self.dt = float(dt)
        self.horizon = int(horizon)
        theta = self._checked_theta(true_theta)
        schedule = self._checked_schedule(goal_schedule)
        self.schedule_size = len(schedule)
        self._solver = NewtonOCPSolver(model, self.dt, AGENT_SOLVER_OPTIONS)
        n, m = model.state_size, model.input_size
        # No plan yet (step -1): the outputs come from the Context's parameters.
        empty = AgentPlan(-1, 0, np.zeros((0, m)), schedule[0][1])
        self._plan_index = self.DeclareAbstractState(AbstractValue.Make(empty))
        self._theta_index = self.DeclareNumericParameter(BasicVector(theta))
        self._schedule_index = self.DeclareNumericParameter(BasicVector(self._flat_schedule(schedule)))
        self.DeclareVectorInputPort("state", n)
        ticket = {self.abstract_state_ticket(self._plan_index), self.all_parameters_ticket()}
        self.DeclareVectorOutputPort(
            model.input_port_name, m, weak_method(self._calc_input), prerequisites_of_calc=ticket
        )
        self.DeclareVectorOutputPort(
            "current_goal", model.goal_size, weak_method(self._calc_goal), prerequisites_of_calc=ticket
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(weak_method(self._initialize))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.dt, 0.5 * self.dt, weak_method(self._advance))

    def _checked_theta(self, true_theta) -> np.ndarray:
        theta = np.array(true_theta, dtype=float).reshape(-1)
        if theta.shape != (self.model.parameter_size,) or not np.all(np.isfinite(theta)):
            raise ValueError(f"true_theta: expected {self.model.parameter_size} finite numbers")
        return theta

    def _checked_schedule(self, goal_schedule) -> list[tuple[int, np.ndarray]]:
        schedule = normalise_goal_schedule(self.model, goal_schedule)
        late = [step for step, _ in schedule if step >= self.horizon]
        if late:
            raise ValueError(
                f"goal_schedule: expected switch steps below the horizon {self.horizon}, got {late}"
            )
        return schedule

    def _flat_schedule(self, schedule: list[tuple[int, np.ndarray]]) -> np.ndarray:
        return np.concatenate([np.concatenate([[step], goal]) for step, goal in schedule])

    def get_plan(self, context) -> AgentPlan:
        """The plan in force in ``context``."""
        return context.get_abstract_state(self._plan_index).get_value()

    def get_true_theta(self, context) -> np.ndarray:
        """The agent's true theta in ``context`` (its goal entries are not used)."""
        return context.get_numeric_parameter(self._theta_index).CopyToVector()

    def set_true_theta(self, context, true_theta) -> None:
        """Sets the agent's true theta in ``context``.

        Args:
            context: the agent's context.
            true_theta: the model's full theta (parameter size, finite); its goal entries are
                not used (the goal schedule gives the goals).
        """
        context.get_mutable_numeric_parameter(self._theta_index).SetFromVector(
            self._checked_theta(true_theta)
        )

    def get_goal_schedule(self, context) -> list[tuple[int, np.ndarray]]:
        """The goal schedule in ``context``: (step, full goal vector) pairs, by step."""
        flat = context.get_numeric_parameter(self._schedule_index).CopyToVector()
        rows = flat.reshape(self.schedule_size, 1 + self.model.goal_size)
        return [(int(row[0]), row[1:].copy()) for row in rows]

    def set_goal_schedule(self, context, goal_schedule: Sequence) -> None:
        """Sets the goal schedule in ``context``.

        Args:
            context: the agent's context.
            goal_schedule: (step, goal) pairs, first step 0 and steps increasing; a goal may be
                its position entries only. It must have as many entries as the constructor's.
        """
        schedule = self._checked_schedule(goal_schedule)
        if len(schedule) != self.schedule_size:
            raise ValueError(
                f"goal_schedule: this agent was built for {self.schedule_size} entries, got {len(schedule)}"
            )
        context.get_mutable_numeric_parameter(self._schedule_index).SetFromVector(
            self._flat_schedule(schedule)
        )

    def _state(self, context, step: int) -> np.ndarray:
        """The ``state`` input, which the agent plans from at ``step``; finite (ValueError)."""
        state = np.array(self.GetInputPort("state").Eval(context))
        if not np.all(np.isfinite(state)):
            raise ValueError(
                f"GoalSwitchingAgent: its 'state' input is not finite at step {step} ({state}); the "
                "plant it is connected to diverged or was given a non-finite state"
            )
        return state

    def _next_plan(self, context, step: int, current: AgentPlan | None) -> AgentPlan:
        goal = switch_goal(self.get_goal_schedule(context), step)
        state = None if goal is None else self._state(context, step)
        return next_plan(self._solver, self.get_true_theta(context), self.horizon, step, state, goal, current)

    def _step_at(self, time: float) -> int:
        """The step whose plan is in force at ``time``: the number of re-planning events before
        it, at the times Drake gives them (dt/2 + j dt, computed as it does, so that a time one
        rounding error after an event counts it)."""
        offset = 0.5 * self.dt
        step = max(0, math.floor((time - offset) / self.dt))
        while step > 0 and offset + (step - 1) * self.dt >= time:
            step -= 1
        while offset + step * self.dt < time:
            step += 1
        return step

    def _inputs(self, context) -> tuple:
        """What a plan rests on besides the state it starts from: the Context's true theta and
        goal schedule."""
        schedule = context.get_numeric_parameter(self._schedule_index).CopyToVector()
        return tuple(self.get_true_theta(context)), tuple(schedule)

    def _initialize(self, context, state):
        step = self._step_at(context.get_time())
        current = self.get_plan(context)
        inputs = self._inputs(context)
        if 0 < step == current.step and current.made_with == inputs:
            return  # initialized again mid-run with the same inputs: the plan in force is kept
        goal = goal_in_force(self.get_goal_schedule(context), step)
        state_now = self._state(context, step)
        plan = next_plan(self._solver, self.get_true_theta(context), self.horizon, step, state_now, goal)
        state.get_mutable_abstract_state(self._plan_index).set_value(replace(plan, made_with=inputs))

    def _advance(self, context, state):
        current = self.get_plan(context)
        new = self._next_plan(context, current.step + 1, current)
        new = replace(new, made_with=self._inputs(context))
        state.get_mutable_abstract_state(self._plan_index).set_value(new)

    def _calc_input(self, context, output):
        control = self.get_plan(context).control()
        if control is None:
            control = self.model.nominal_input(self.get_true_theta(context))
        output.SetFromVector(control)

    def _calc_goal(self, context, output):
        plan = self.get_plan(context)
        output.SetFromVector(plan.goal if plan.step >= 0 else self.get_goal_schedule(context)[0][1])
