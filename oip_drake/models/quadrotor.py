"""The quadrotor of the paper and of the authors' reference code: 13 states, four rotor thrusts."""

from __future__ import annotations

import numpy as np

from oip_drake.model import ControlModel, ParameterBlock, ParameterLayout
from oip_drake.validation import positive_number

GRAVITY = 10.0

STATE_NAMES = (
    "rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz",
)  # fmt: skip
INPUT_NAMES = ("f1", "f2", "f3", "f4")


def rotation_matrix(q):
    """Body-to-inertial rotation matrix (3 x 3) of the Hamilton quaternion ``q`` = [w, x, y, z]
    (the unit-quaternion formula, used as is for non-unit q)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternion_product(p, q):
    """The Hamilton product p (x) q of quaternions [w, x, y, z]."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return np.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quaternion_rate(q, w):
    """q' = 1/2 Omega(w) q for the quaternion ``q`` and the body rate ``w``."""
    wx, wy, wz = w
    omega = np.array(
        [
            [0, -wx, -wy, -wz],
            [wx, 0, wz, -wy],
            [wy, -wz, 0, wx],
            [wz, wy, -wx, 0],
        ]
    )
    return 0.5 * omega.dot(q)


def attitude_error(q, q_goal):
    """3 - trace(R(q_g)' R(q)) of the quaternions ``q`` and ``q_goal``: zero when they agree."""
    return 3 - np.trace(rotation_matrix(q_goal).T.dot(rotation_matrix(q)))


def squared_norm(v):
    """v . v, for any scalar type."""
    return v.dot(v)


class Quadrotor(ControlModel):
    """Rigid-body quadrotor with four rotor thrusts as inputs.

    State [r, v, q, w] (13), input [f1..f4], theta = [Jx, Jy, Jz, mass, l, c, w_thrust,
    w_r, w_v, w_q, w_w, r_g, v_g, q_g, w_g] (24). Gravity is a constant of the model.

    Args:
        gravity: g in m/s^2 (default 10, the paper's and the reference code's).
    """

    name = "quadrotor"
    state_names = STATE_NAMES
    input_port_name = "thrusts"
    input_names = INPUT_NAMES
    parameter_layout = ParameterLayout(
        [
            ParameterBlock("dynamics", ("Jx", "Jy", "Jz", "mass", "l", "c")),
            ParameterBlock("running_weights", ("w_thrust",)),
            ParameterBlock("final_weights", ("w_r", "w_v", "w_q", "w_w")),
            ParameterBlock("goal", tuple(f"goal_{name}" for name in STATE_NAMES)),
        ]
    )
    goal_position_indices = (0, 1, 2)
    position_state_indices = (0, 1, 2)
    velocity_state_indices = (3, 4, 5)
    #: The sample periods this model is meant for (the reference scenarios use 0.15 s).
    dt_range = (1e-3, 0.5)

    def __init__(self, gravity: float = GRAVITY):
        self.gravity = positive_number(gravity, "gravity")

    def continuous_dynamics(self, x, u, p):
        jx, jy, jz, mass, arm, torque_coefficient = p
        v, q, w = x[3:6], x[6:10], x[10:13]
        f1, f2, f3, f4 = u
        thrust = f1 + f2 + f3 + f4
        acceleration = rotation_matrix(q)[:, 2] * (thrust / mass) + np.array([0.0, 0.0, -self.gravity])
        moment = np.array(
            [
                (-f2 + f4) * arm / 2,
                (-f1 + f3) * arm / 2,
                (f1 - f2 + f3 - f4) * torque_coefficient,
            ]
        )
        inertia = np.array([jx, jy, jz])
        gyroscopic = np.cross(w, inertia * w)
        angular_acceleration = (moment - gyroscopic) / inertia
        return np.concatenate([v, acceleration, quaternion_rate(q, w), angular_acceleration])

    def running_features(self, x, u, goal):
        return np.array([squared_norm(u)])

    def final_features(self, x, goal):
        return np.array(
            [
                squared_norm(x[0:3] - goal[0:3]),
                squared_norm(x[3:6] - goal[3:6]),
                attitude_error(x[6:10], goal[6:10]),
                squared_norm(x[10:13] - goal[10:13]),
            ]
        )

    def default_theta(self) -> np.ndarray:
        goal = np.zeros(13)
        goal[6] = 1.0
        return np.concatenate([[1.0, 1.0, 1.0, 1.0, 0.4, 0.01, 0.1, 10.0, 1.0, 5.0, 1.0], goal])

    def default_initial_state(self) -> np.ndarray:
        x0 = np.zeros(13)
        x0[6] = 1.0
        return x0

    #: The quaternion's entries in the state, which :meth:`normalised_state` scales to unit norm.
    QUATERNION = slice(6, 10)

    def normalised_state(self, x: np.ndarray) -> np.ndarray:
        """The state ``x`` with its quaternion (entries 6..9) scaled to unit norm."""
        out = np.array(x, dtype=float)
        norm = np.linalg.norm(out[self.QUATERNION])
        if norm > 0:
            out[self.QUATERNION] /= norm
        return out

    #: The prior variance of the quaternion's entries and of the body rates (rad/s)^2 in the
    #: estimated start state where they are not measured: a quadrotor in normal flight is
    #: within about 10 degrees of level and turns at a few tenths of a rad/s. Measured on
    #: replays measuring x, y only (four 10 s flights, 5 mm noise): final goal distance
    #: 0.0027-0.0048 m against 0.0042-0.029 m with the generic variance 1; with 30 mm noise
    #: 0.013-0.022 m against 0.10-8.7 m.
    ATTITUDE_START_VARIANCE = 0.01

    def unmeasured_start_variance(self) -> np.ndarray:
        """1 on the position and velocity entries, :attr:`ATTITUDE_START_VARIANCE` on the
        quaternion and the body rates (the entries from the quaternion on)."""
        variance = super().unmeasured_start_variance()
        variance[self.QUATERNION.start :] = self.ATTITUDE_START_VARIANCE
        return variance

    def normalised_state_jacobian(self, x: np.ndarray) -> np.ndarray:
        """The derivative of :meth:`normalised_state` at the state ``x``: (I - q q' / |q|^2) / |q|
        on the quaternion q, the identity elsewhere."""
        jacobian = np.eye(self.state_size)
        quaternion = np.asarray(x, dtype=float)[self.QUATERNION]
        norm = np.linalg.norm(quaternion)
        if norm > 0:
            unit = quaternion / norm
            jacobian[self.QUATERNION, self.QUATERNION] = (np.eye(4) - np.outer(unit, unit)) / norm
        return jacobian

    #: The prior variance of each quaternion entry from which the half-turn hypotheses are
    #: offered: a half-turn about a body axis moves the unit quaternion q to q (x) i (or j, k),
    #: orthogonal to q at distance sqrt(2), which is inside the 99 % region of a 3-degree-of-
    #: freedom attitude error (chi-square 11.34) when 2 / variance <= 11.34.
    HALF_TURN_VARIANCE = 2.0 / 11.34

    def start_state_hypotheses(
        self, x: np.ndarray, covariance: np.ndarray, measured: np.ndarray
    ) -> list[np.ndarray]:
        """The observed start state ``x`` turned half a turn about each body axis (q (x) i,
        q (x) j, q (x) k), when the quaternion is measured (``measured``) and its prior variance
        in ``covariance`` is at least :attr:`HALF_TURN_VARIANCE` on every entry (normal noise
        above about 0.42): with noise 0.5 on each entry the normalised observed quaternion is
        more than 90 degrees from the true attitude in 4 of 10 trials. Otherwise none."""
        quaternion = self.QUATERNION
        variances = np.diag(np.asarray(covariance, dtype=float))[quaternion]
        if not (np.all(np.asarray(measured)[quaternion]) and np.all(variances >= self.HALF_TURN_VARIANCE)):
            return []
        out = []
        for axis in range(3):
            unit = np.zeros(4)
            unit[1 + axis] = 1.0
            turned = np.array(x, dtype=float)
            turned[quaternion] = quaternion_product(turned[quaternion], unit)
            out.append(turned)
        return out

    def nominal_input(self, theta: np.ndarray) -> np.ndarray:
        mass = theta[3]
        return np.full(4, mass * self.gravity / 4)

    def default_goal_guess(self) -> np.ndarray:
        goal = np.zeros(13)
        goal[6] = 1.0
        return goal
