"""The intention estimator on a user's own MultibodyPlant: a two-link arm from an inline URDF.

A ``MultibodyPlant`` (continuous, no downloads) is adapted with
:func:`oip_drake.models.from_drake_system`: its dynamics come from its manipulator equations
(mass matrix, bias term and gravity forces, all Drake symbolic), the goal is the arm's final
joint configuration. The diagram holds the plant itself (discretised by Drake with one Euler
step per period), an agent that plans with the true goal, and the estimator fed by the plant's
``state`` output. The last line printed is the goal error.

Usage: python examples/own_multibody_plant.py
"""

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from oip_drake.estimator import FilterSettings
from oip_drake.models import from_drake_system
from oip_drake.systems import GoalSwitchingAgent, IntentionEstimator
from oip_drake.systems.lifetime import release

#: A planar two-link arm hanging from a fixed base, both joints actuated (1 m links, 1 kg each).
ARM_URDF = """<?xml version="1.0"?>
<robot name="two_link_arm">
  <link name="base"/>
  <link name="upper">
    <inertial><origin xyz="0 0 -0.5"/><mass value="1.0"/>
      <inertia ixx="0.083" ixy="0" ixz="0" iyy="0.083" iyz="0" izz="0.001"/></inertial>
  </link>
  <link name="lower">
    <inertial><origin xyz="0 0 -0.5"/><mass value="1.0"/>
      <inertia ixx="0.083" ixy="0" ixz="0" iyy="0.083" iyz="0" izz="0.001"/></inertial>
  </link>
  <joint name="base_weld" type="fixed"><parent link="world"/><child link="base"/></joint>
  <joint name="shoulder" type="continuous">
    <parent link="base"/><child link="upper"/><axis xyz="0 1 0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="upper"/><child link="lower"/><origin xyz="0 0 -1"/><axis xyz="0 1 0"/>
  </joint>
  <transmission type="SimpleTransmission" name="shoulder_drive">
    <actuator name="shoulder_motor"/><joint name="shoulder"/>
  </transmission>
  <transmission type="SimpleTransmission" name="elbow_drive">
    <actuator name="elbow_motor"/><joint name="elbow"/>
  </transmission>
</robot>
"""

DT = 0.05
HORIZON = 80
GOAL = np.array([0.9, -0.6])  # shoulder and elbow angles (rad) at the final time


def two_link_arm() -> MultibodyPlant:
    plant = MultibodyPlant(time_step=0.0)
    Parser(plant).AddModelsFromString(ARM_URDF, "urdf")
    plant.Finalize()
    plant.set_name("two_link_arm")
    return plant


def main() -> float:
    arm = two_link_arm()
    model = from_drake_system(
        arm,
        name="two-link-arm",
        goal_state_indices=(0, 1),
        final_blocks={"w_q": ((0, 1), 10.0), "w_v": ((2, 3), 1.0)},
        velocity_state_indices=(2, 3),
        input_weight=0.01,
    )
    true_theta = model.default_theta()
    guess = true_theta.copy()
    guess[model.parameter_layout.goal_slice] = 0.0
    settings = FilterSettings.from_scalars(model, P0=1e-7, P0_goal_position=1e-3, R=1e-7)

    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("arm", model.make_plant(DT))
    agent = builder.AddNamedSystem("agent", GoalSwitchingAgent(model, DT, HORIZON, true_theta, [(0, GOAL)]))
    estimator = builder.AddNamedSystem(
        "intention_estimator",
        IntentionEstimator(
            model, dt=DT, horizon=HORIZON, memory=10, initial_theta=guess, filter_settings=settings
        ),
    )
    builder.Connect(agent.GetOutputPort("actuation"), plant.GetInputPort("actuation"))
    builder.Connect(plant.GetOutputPort("state"), agent.GetInputPort("state"))
    builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("observation"))
    diagram = builder.Build()
    try:
        simulator = Simulator(diagram)
        simulator.Initialize()
        simulator.AdvanceTo(HORIZON * DT)
        context = estimator.GetMyContextFromRoot(simulator.get_context())
        goal = estimator.GetOutputPort("goal_estimate").Eval(context)
        final_state = plant.GetOutputPort("state").Eval(plant.GetMyContextFromRoot(simulator.get_context()))
    finally:
        release(diagram)
    print(f"arm's final joint angles: {np.round(final_state[:2], 3)} rad; its goal: {GOAL} rad")
    print(f"estimated goal: {np.round(goal, 4)} rad")
    error = float(np.linalg.norm(goal - GOAL))
    print(f"goal error: {error:.3g} rad")
    return error


if __name__ == "__main__":
    main()
