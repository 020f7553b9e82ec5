"""The intention estimator in a diagram of your own: wire it, simulate it, read its outputs.

The observed agent here is the library's quadrotor (a plant driven by a planner that re-plans when
its goal switches); in your diagram the estimator's ``observation`` input takes whatever system
outputs the agent's measured state, one sample per period ``dt``. Run:

    python examples/own_diagram.py

The last line printed is the final goal error ||goal estimate - true goal||^2.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from oip_drake.estimator import FilterSettings
from oip_drake.models import get_model
from oip_drake.systems import GoalSwitchingAgent, IntentionEstimator, ModelPlant
from oip_drake.systems.estimator import STATUS_CODES, STATUS_FIELDS

DT, HORIZON, MEMORY = 0.15, 60, 10  # sample period (s), final time T (steps), window T_m (steps)


def main() -> float:
    """Builds and simulates the diagram; prints the estimate and returns the final goal error."""
    model = get_model("quadrotor")  # state [r, v, q, w] (13), theta (24), goal = a full state (13)
    truth = model.default_theta()
    goals = [(0, model.goal_from_position((2, 10, 1))), (20, model.goal_from_position((10, 5, 1)))]

    builder = DiagramBuilder()  # your agent: here the library's quadrotor and its planner
    plant = builder.AddSystem(ModelPlant(model, DT, model.default_initial_state()))
    agent = builder.AddSystem(GoalSwitchingAgent(model, DT, HORIZON, truth, goals))
    builder.Connect(agent.GetOutputPort("thrusts"), plant.GetInputPort("thrusts"))
    builder.Connect(plant.GetOutputPort("state"), agent.GetInputPort("state"))

    guess = truth.copy()  # dynamics and weights known (roughly, in general); goal guess: the origin
    guess[model.parameter_layout.goal_slice] = model.default_goal_guess()
    settings = FilterSettings.from_scalars(model, P0=1e-7, P0_goal_position=1e-4, R=1e-7)
    estimator = builder.AddSystem(
        IntentionEstimator(
            model, dt=DT, horizon=HORIZON, memory=MEMORY, initial_theta=guess, filter_settings=settings
        )
    )
    builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("observation"))
    goal_log = LogVectorOutput(estimator.GetOutputPort("goal_estimate"), builder, DT)
    status_log = LogVectorOutput(estimator.GetOutputPort("status"), builder, DT)

    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(HORIZON * DT)  # updates at 0, dt, ..., (T - 1) dt; the last log holds the last
    context = simulator.get_context()
    goal_estimate = goal_log.FindLog(context).data()[:, -1]
    codes = status_log.FindLog(context).data()[STATUS_FIELDS.index("code")]
    error = float(np.sum((goal_estimate - goals[-1][1]) ** 2))
    print(f"estimated goal position {np.round(goal_estimate[:3], 3)} (true {goals[-1][1][:3]})")
    updated = int(np.sum(codes == STATUS_CODES["updated"]))
    print(f"{updated} of {HORIZON - 1} updates made, {HORIZON - 1 - updated} skipped")
    print(f"final goal error {error:.4g}")
    return error


if __name__ == "__main__":
    main()
