"""A planar ground robot (the paper's quadruped walk): pose driven by body-frame velocity commands."""

from __future__ import annotations

import numpy as np

from oip_drake.model import ControlModel, ParameterBlock, ParameterLayout

REPULSION_POINT = (0.0, -2.5)


class GroundRobot(ControlModel):
    """State [x, y, psi], input [u1, u2, u3] (forward and lateral speed, yaw rate).

    x' = u1 cos psi - u2 sin psi, y' = u1 sin psi + u2 cos psi, psi' = u3. Running cost
    wu1 u1^2 + wu2 u2^2 + wu3 u3^2 - w_d ||(x, y) - (0, -2.5)||^2, final cost
    w_x ||(x, y) - goal||^2. theta (7) = [w_d, wu1, wu2, wu3, w_x, x_g, y_g]; no dynamics
    parameters.

    As the hardware quadrotor's, the repulsion term rewards distance without bound: with the
    default theta and goal (1, -4) the plan ends within 0.06 m of the goal over 60 s (dt 0.05,
    0.1, 0.2), 0.8-4.7 m off over 70 s, and does not converge over 75 s (dt 0.2), hence
    :attr:`max_horizon_seconds`.
    """

    name = "ground-robot"
    state_names = ("x", "y", "psi")
    input_port_name = "velocity_command"
    input_names = ("u1", "u2", "u3")
    parameter_layout = ParameterLayout(
        [
            ParameterBlock("dynamics", ()),
            ParameterBlock("running_weights", ("w_d", "wu1", "wu2", "wu3")),
            ParameterBlock("final_weights", ("w_x",)),
            ParameterBlock("goal", ("goal_x", "goal_y")),
        ]
    )
    goal_position_indices = (0, 1)
    position_state_indices = (0, 1)
    #: The sample period and horizon of the recorded walk.
    default_dt = 0.1
    default_horizon = 100
    max_horizon_seconds = 60.0

    def continuous_dynamics(self, x, u, p):
        psi = x[2]
        cos, sin = np.cos(psi), np.sin(psi)
        return np.array([u[0] * cos - u[1] * sin, u[0] * sin + u[1] * cos, u[2]])

    def running_features(self, x, u, goal):
        offset = x[0:2] - np.array(REPULSION_POINT)
        return np.array([-offset.dot(offset), u[0] * u[0], u[1] * u[1], u[2] * u[2]])

    def final_features(self, x, goal):
        error = x[0:2] - goal
        return np.array([error.dot(error)])

    def default_theta(self) -> np.ndarray:
        return np.array([0.002, 1.0, 2.0, 0.5, 50.0, 1.5, -5.0])

    def default_initial_state(self) -> np.ndarray:
        return np.zeros(3)
