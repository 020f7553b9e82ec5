"""A planar point mass with linear drag: the small model tests and users can reuse."""

from __future__ import annotations

import numpy as np

from oip_drake.model import ControlModel, ParameterBlock, ParameterLayout


class PlanarPointMass(ControlModel):
    """State [px, py, vx, vy], input force [fx, fy].

    Dynamics p' = v, v' = (u - drag * v) / mass. Running cost w_u ||u||^2, final cost
    w_p ||p - p_g||^2 + w_v ||v - v_g||^2. theta = [mass, drag, w_u, w_p, w_v, goal (4)].
    """

    name = "point-mass"
    state_names = ("px", "py", "vx", "vy")
    input_port_name = "force"
    input_names = ("fx", "fy")
    parameter_layout = ParameterLayout(
        [
            ParameterBlock("dynamics", ("mass", "drag")),
            ParameterBlock("running_weights", ("w_u",)),
            ParameterBlock("final_weights", ("w_p", "w_v")),
            ParameterBlock("goal", ("goal_px", "goal_py", "goal_vx", "goal_vy")),
        ]
    )
    goal_position_indices = (0, 1)
    position_state_indices = (0, 1)
    velocity_state_indices = (2, 3)

    def continuous_dynamics(self, x, u, p):
        mass, drag = p
        velocity = x[2:4]
        return np.concatenate([velocity, (u - drag * velocity) / mass])

    def running_features(self, x, u, goal):
        return np.array([u.dot(u)])

    def final_features(self, x, goal):
        position_error = x[0:2] - goal[0:2]
        velocity_error = x[2:4] - goal[2:4]
        return np.array([position_error.dot(position_error), velocity_error.dot(velocity_error)])

    def default_theta(self) -> np.ndarray:
        return np.array([1.0, 0.5, 0.1, 10.0, 1.0, 3.0, -2.0, 0.0, 0.0])

    def default_initial_state(self) -> np.ndarray:
        return np.zeros(4)
