"""The quadrotor of the paper's hardware experiment (the recorded motion-capture flight).

The rigid body of :class:`~oip_drake.models.quadrotor.Quadrotor` (same equations, reused here)
with g = 9.81 and the torque coefficient c = 0.02 fixed, a running cost with an altitude hold and
a weak repulsion from the point (0, 5) (written with a minus sign, as in the authors' code; the
paper prints a plus), and a goal that is a position only.
"""

from __future__ import annotations

import numpy as np

from oip_drake.model import ParameterBlock, ParameterLayout
from oip_drake.models.quadrotor import STATE_NAMES, Quadrotor, attitude_error, squared_norm
from oip_drake.validation import positive_number

HARDWARE_GRAVITY = 9.81
TORQUE_COEFFICIENT = 0.02
INPUT_WEIGHT = 0.1
ALTITUDE_WEIGHT = 100.0
ALTITUDE = 0.6
REPULSION_POINT = (0.0, 5.0)
IDENTITY_QUATERNION = (1.0, 0.0, 0.0, 0.0)


class QuadrotorHardware(Quadrotor):
    """The hardware-experiment quadrotor: state [r, v, q, w] (13), thrusts f1..f4.

    Running cost 0.1 ||u||^2 + 100 (z - 0.6)^2 - w_d ||r_xy - (0, 5)||^2; final cost
    w_r ||r - r_g||^2 + w_v ||v||^2 + w_q (3 - trace R(q)) + w_w ||w||^2.
    theta (13) = [Jx, Jy, Jz, mass, l, w_d, w_r, w_v, w_q, w_w, r_g (3)].

    The repulsion term rewards distance without bound, so over a long horizon the cost is
    unbounded below: with the default w_d = 4e-4 the OCP has a solution up to a horizon of 15 s
    (measured from hover at the origin to (2.5, 1.5, 0.6): converged at 15.0 s with dt 0.05,
    0.1 and 0.15; the solver drives the position to 1e6 m at 15.5, 16 and 15.9 s). A larger
    w_d or a farther goal shortens that (:attr:`max_horizon_seconds`; at dt 0.1 goals 28 and
    40 m away fail over 15 s and converge over 10 and 13 s).

    Args:
        torque_coefficient: the rotor torque coefficient c, fixed (default 0.02).
    """

    name = "quadrotor-hardware"
    parameter_layout = ParameterLayout(
        [
            ParameterBlock("dynamics", ("Jx", "Jy", "Jz", "mass", "l")),
            ParameterBlock("running_weights", ("w_d",)),
            ParameterBlock("final_weights", ("w_r", "w_v", "w_q", "w_w")),
            ParameterBlock("goal", tuple(f"goal_{name}" for name in STATE_NAMES[:3])),
        ]
    )
    goal_position_indices = (0, 1, 2)
    position_state_indices = (0, 1, 2)
    velocity_state_indices = (3, 4, 5)
    #: The sample period and horizon of the hardware experiment.
    default_dt = 0.1
    default_horizon = 100
    max_horizon_seconds = 15.0

    def __init__(self, torque_coefficient: float = TORQUE_COEFFICIENT):
        super().__init__(gravity=HARDWARE_GRAVITY)
        self.torque_coefficient = positive_number(torque_coefficient, "torque_coefficient")

    def continuous_dynamics(self, x, u, p):
        return super().continuous_dynamics(x, u, np.append(np.asarray(p), self.torque_coefficient))

    def running_features(self, x, u, goal):
        """The repulsion feature of state ``x``, -||r_xy - (0, 5)||^2 (weighted by w_d); the input
        ``u`` and the ``goal`` enter only the fixed terms and the final cost."""
        offset = x[0:2] - np.array(REPULSION_POINT)
        return np.array([-squared_norm(offset)])

    def running_cost(self, x, u, theta):
        """0.1 ||u||^2 + 100 (z - 0.6)^2 plus the weighted repulsion, for ``x``, ``u`` and ``theta``."""
        fixed = INPUT_WEIGHT * squared_norm(u) + ALTITUDE_WEIGHT * (x[2] - ALTITUDE) ** 2
        return fixed + super().running_cost(x, u, theta)

    def final_features(self, x, goal):
        """[||r - r_g||^2, ||v||^2, 3 - trace R(q), ||w||^2] of the final state ``x``; ``goal`` is r_g."""
        return np.array(
            [
                squared_norm(x[0:3] - goal),
                squared_norm(x[3:6]),
                attitude_error(x[6:10], np.array(IDENTITY_QUATERNION)),
                squared_norm(x[10:13]),
            ]
        )

    def default_theta(self) -> np.ndarray:
        return np.array([1.2, 0.9, 1.1, 1.1, 0.4, 0.0004, 10.0, 11.0, 96.0, 11.0, 2.0, 0.0, ALTITUDE])

    def default_initial_state(self) -> np.ndarray:
        """Hover at rest at (0, 0, 0.6), level."""
        x0 = super().default_initial_state()
        x0[2] = ALTITUDE
        return x0

    def default_goal_guess(self) -> np.ndarray:
        return np.array([0.0, 0.0, ALTITUDE])
