"""The control model of an observed agent: sizes, parameter layout and scalar-generic equations.

A model is written once, in code that runs on ``float``, ``AutoDiffXd`` and
``pydrake.symbolic.Expression`` alike. Everything the solvers need (discrete dynamics, cost,
their first and second derivatives) is derived from it by :mod:`oip_drake.derivatives`.

The parameter vector ``theta`` is laid out in four named blocks, always in this order:
``dynamics`` (p), ``running_weights`` (w_r), ``final_weights`` (w_f) and ``goal`` (x_g).
"""

from __future__ import annotations

import abc
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from oip_drake.validation import finite_vector, is_real

BLOCK_KINDS = ("dynamics", "running_weights", "final_weights", "goal")


@dataclass(frozen=True)
class ParameterBlock:
    """One named block of theta.

    Args:
        kind: one of :data:`BLOCK_KINDS`.
        labels: the names of the block's entries, in order.
    """

    kind: str
    labels: tuple[str, ...]

    def __post_init__(self) -> None:
        if self.kind not in BLOCK_KINDS:
            raise ValueError(f"ParameterBlock.kind must be one of {BLOCK_KINDS}, got {self.kind!r}")

    @property
    def size(self) -> int:
        """The number of entries."""
        return len(self.labels)


class ParameterLayout:
    """The layout of theta: the four blocks of :data:`BLOCK_KINDS`, in order.

    Args:
        blocks: one :class:`ParameterBlock` per kind, in the order of :data:`BLOCK_KINDS` (a
            block may be empty, e.g. a model without dynamics parameters).

    Attributes:
        slices: block kind -> the slice of theta it occupies.
        size: s, the length of theta.
        labels: the names of all entries of theta, in order.
    """

    def __init__(self, blocks: Sequence[ParameterBlock]):
        kinds = tuple(block.kind for block in blocks)
        if kinds != BLOCK_KINDS:
            raise ValueError(f"ParameterLayout needs the blocks {BLOCK_KINDS} in order, got {kinds}")
        self.blocks = tuple(blocks)
        self.slices: dict[str, slice] = {}
        start = 0
        for block in self.blocks:
            self.slices[block.kind] = slice(start, start + block.size)
            start += block.size
        self.size = start
        self.labels = tuple(label for block in self.blocks for label in block.labels)

    def block(self, kind: str) -> ParameterBlock:
        """The block of ``kind`` (one of :data:`BLOCK_KINDS`)."""
        return self.blocks[BLOCK_KINDS.index(kind)]

    def split(self, theta):
        """Returns (p, w_r, w_f, goal) as views of ``theta`` (an array of size s)."""
        return tuple(theta[self.slices[kind]] for kind in BLOCK_KINDS)

    @property
    def goal_slice(self) -> slice:
        """The slice of theta that holds the goal."""
        return self.slices["goal"]

    @property
    def non_goal_mask(self) -> np.ndarray:
        """True for the physical parameters and weights (the entries kept above the floor)."""
        mask = np.ones(self.size, dtype=bool)
        mask[self.goal_slice] = False
        return mask


#: The default prior variance of an unmeasured entry of the estimated start state
#: (:meth:`ControlModel.unmeasured_start_variance`).
UNMEASURED_START_VARIANCE = 1.0


class ControlModel(abc.ABC):
    """An optimal-control model of an agent.

    Subclasses set the class attributes and write three scalar-generic methods:
    :meth:`continuous_dynamics`, :meth:`running_features` and :meth:`final_features`
    (or override :meth:`running_cost` / :meth:`final_cost` for costs that are not a weighted sum
    of features). Arguments are 1-D numpy arrays whose dtype is ``float`` or ``object``
    (``AutoDiffXd`` or ``Expression``); return a 1-D numpy array (or a scalar for costs).
    """

    #: Registry name, e.g. ``"quadrotor"``.
    name: str
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    parameter_layout: ParameterLayout
    #: Indices, within the goal block, of the goal's position entries (for err3).
    goal_position_indices: tuple[int, ...]
    #: Indices, within the state, that the goal's position entries correspond to.
    position_state_indices: tuple[int, ...]
    #: The state entries that are the time derivatives of ``position_state_indices`` (same
    #: order), or () when the state has none. With positions measured and these not, the
    #: estimator fills them by finite differences of the measured positions.
    velocity_state_indices: tuple[int, ...] = ()
    #: The sample periods (s) a scenario may use, [low, high]: below ``low`` a horizon of useful
    #: length needs an absurd number of steps, above ``high`` the forward-Euler step no longer
    #: approximates the continuous dynamics. Models override it.
    dt_range: tuple[float, float] = (1e-3, 1.0)
    #: The longest horizon (s) over which the OCP of the model's default theta has a solution
    #: for a goal a few metres from the start, when that is limited: beyond it the cost is
    #: unbounded below (the solver then fails, slowly; a farther goal or larger weights can
    #: shorten it). None: no limit known. The agent's error and the replay's horizon check use it.
    max_horizon_seconds: float | None = None
    #: The unit of the position entries (figure labels; e.g. "rad" for joint angles).
    position_unit: str = "m"
    #: The name of the input vector: the plant's input port and the agent's output port are named
    #: after it (snake_case noun, e.g. ``"thrusts"``).
    input_port_name: str = "input"

    def checked_dt(self, dt: float) -> float:
        """``dt`` (s) as a float when it lies in :attr:`dt_range`; else ValueError naming it."""
        low, high = self.dt_range
        expected = f"dt: expected a number in [{low:g}, {high:g}] s for model {self.name!r}, got"
        if isinstance(dt, bool) or not isinstance(dt, numbers.Real):
            raise ValueError(f"{expected} {dt!r}")
        if not low <= dt <= high:
            raise ValueError(f"{expected} {dt:g}")
        return float(dt)

    @property
    def state_size(self) -> int:
        """n, the size of the state."""
        return len(self.state_names)

    @property
    def input_size(self) -> int:
        """m, the size of the input."""
        return len(self.input_names)

    @property
    def parameter_size(self) -> int:
        """s, the size of theta."""
        return self.parameter_layout.size

    @property
    def goal_size(self) -> int:
        """The size of the goal block of theta."""
        return self.parameter_layout.block("goal").size

    # --- equations, written once ------------------------------------------------------------

    @abc.abstractmethod
    def continuous_dynamics(self, x, u, p):
        """Returns xdot = f(x, u; p).

        Args:
            x: the state (n,).
            u: the input (m,).
            p: the dynamics block of theta.
        """

    @abc.abstractmethod
    def running_features(self, x, u, goal):
        """Returns c_r(x, u, x_g), one entry per running weight.

        Args:
            x: the state (n,).
            u: the input (m,).
            goal: the goal block of theta.
        """

    @abc.abstractmethod
    def final_features(self, x, goal):
        """Returns c_f(x_N, x_g), one entry per final weight.

        Args:
            x: the final state x_N (n,).
            goal: the goal block of theta.
        """

    def running_cost(self, x, u, theta):
        """Returns w_r . c_r(x, u, x_g) for state ``x``, input ``u`` and the whole ``theta``;
        override for costs with fixed terms."""
        _, w_r, _, goal = self.parameter_layout.split(theta)
        return _dot(w_r, self.running_features(x, u, goal))

    def final_cost(self, x, theta):
        """Returns w_f . c_f(x_N, x_g) for the final state ``x`` and the whole ``theta``."""
        _, _, w_f, goal = self.parameter_layout.split(theta)
        return _dot(w_f, self.final_features(x, goal))

    def euler_step(self, x, u, p, dt: float):
        """The forward-Euler step x + dt f(x, u; p) of state ``x``, input ``u``, dynamics
        parameters ``p`` and period ``dt`` (the reference code's discretisation)."""
        return x + dt * self.continuous_dynamics(x, u, p)

    def discrete_dynamics(self, x, u, theta, dt: float):
        """The discrete map F(x, u; theta) that the agent and the estimator use, at period ``dt``."""
        return self.euler_step(x, u, theta[self.parameter_layout.slices["dynamics"]], dt)

    # --- defaults ---------------------------------------------------------------------------

    @abc.abstractmethod
    def default_theta(self) -> np.ndarray:
        """The true parameters used by the reference scenarios (goal entries included)."""

    @abc.abstractmethod
    def default_initial_state(self) -> np.ndarray:
        """The start state of the reference scenarios."""

    def exceeds_max_horizon(self, steps: int, dt: float) -> bool:
        """Whether ``steps`` of ``dt`` seconds are longer than :attr:`max_horizon_seconds` (up to
        rounding: 100 steps of 0.15 s are 15 s); False when the model knows no limit."""
        limit = self.max_horizon_seconds
        return limit is not None and steps * dt > limit * (1 + 1e-9)

    def unmeasured_start_variance(self) -> np.ndarray:
        """The prior variance of each state entry (n,) of the estimated start state where the
        observation does not measure it (the fill rules give its value); default
        :data:`UNMEASURED_START_VARIANCE` everywhere, a wide prior. A model that knows the scale
        of some entries (a quadrotor's attitude and body rates) narrows them: an entry that no
        observation measures otherwise absorbs the innovations of the measured ones."""
        return np.full(self.state_size, UNMEASURED_START_VARIANCE)

    def normalised_state(self, x: np.ndarray) -> np.ndarray:
        """``x`` projected onto the model's state manifold (e.g. a unit quaternion); default: x."""
        return np.array(x, dtype=float)

    def normalised_state_jacobian(self, x: np.ndarray) -> np.ndarray:
        """The derivative of :meth:`normalised_state` at ``x`` (n x n); default: the identity.

        The estimator maps its start-state covariance through it, so that a direction the
        projection removes (e.g. a quaternion's norm) carries no variance."""
        return np.eye(self.state_size)

    def start_state_hypotheses(
        self, x: np.ndarray, covariance: np.ndarray, measured: np.ndarray
    ) -> list[np.ndarray]:
        """Other start states that an observation ``x`` with the prior ``covariance`` (n x n) does
        not rule out, for observations so noisy that a filter linearised at ``x`` may settle in
        the wrong basin (e.g. a quadrotor's attitude from a quaternion with noise 0.5 on each
        entry); ``measured`` is a boolean mask of the measured entries. The estimator compares
        them by the likelihood of their first innovations and keeps the best (see
        :class:`~oip_drake.estimator.FilterSettings`). Default: none."""
        return []

    def nominal_input(self, theta: np.ndarray) -> np.ndarray:
        """An input that makes a sensible cold start for the OCP solver, given ``theta``
        (default: zeros)."""
        return np.zeros(self.input_size)

    def default_goal_guess(self) -> np.ndarray:
        """The estimator's default initial goal guess."""
        return np.zeros(self.goal_size)

    @property
    def goal_position_parameter_indices(self) -> list[int]:
        """The indices, within theta, of the goal's position entries (``goal_position_indices``
        offset by the goal block's start)."""
        start = self.parameter_layout.goal_slice.start
        return [start + int(i) for i in self.goal_position_indices]

    def goal_from_position(self, position: Sequence[float]) -> np.ndarray:
        """The full goal vector for a goal given by its ``position`` entries only (the other
        entries from :meth:`default_theta`)."""
        size = len(self.goal_position_indices)
        position = _finite_numbers(position, size, "position")
        goal = self.default_theta()[self.parameter_layout.goal_slice].copy()
        goal[list(self.goal_position_indices)] = position
        return goal

    def theta_with_goal(self, theta: np.ndarray, goal: Sequence[float]) -> np.ndarray:
        """A copy of ``theta`` (as floats) with its goal block replaced by the full goal vector ``goal``:
        the theta an agent plans with when it heads for ``goal``."""
        out = _finite_numbers(theta, self.parameter_size, "theta")
        size = np.size(goal) if isinstance(goal, (Sequence, np.ndarray)) else None
        if size == len(self.goal_position_indices) and size != self.goal_size:
            raise ValueError(
                f"goal: expected the full goal vector ({self.goal_size} numbers), got its "
                f"{size} position entries; goal_from_position() makes the full vector"
            )
        out[self.parameter_layout.goal_slice] = _finite_numbers(goal, self.goal_size, "goal")
        return out

    def __repr__(self) -> str:
        sizes = f"n={self.state_size}, m={self.input_size}, s={self.parameter_size}"
        return f"<{type(self).__name__} {self.name!r}: {sizes}>"


def _dot(weights, features):
    """sum_i w_i c_i (0 for an empty block), in the scalar type of the arguments."""
    if len(weights) != len(features):
        raise ValueError(f"expected one feature per weight: {len(weights)} weights, {len(features)} features")
    if not len(weights):
        return 0.0
    total = weights[0] * features[0]
    for w, c in zip(weights[1:], features[1:], strict=True):
        total = total + w * c
    return total


def _finite_numbers(value, size: int, name: str) -> np.ndarray:
    """:func:`~oip_drake.validation.finite_vector`, where a single number also counts as one
    entry (a block of size 1)."""
    if size == 1 and isinstance(value, (numbers.Real, np.ndarray)) and np.ndim(value) == 0:
        value = [value]
    return finite_vector(value, size, name)


def _indices(model: ControlModel, attribute: str, bound: int, what: str) -> tuple[int, ...]:
    """The model's ``attribute`` as distinct integer indices in [0, ``bound``), else ValueError."""
    value = getattr(model, attribute, None)
    try:
        indices = tuple(value)
    except TypeError:
        indices = None
    valid = indices is not None and all(
        isinstance(i, (int, np.integer)) and not isinstance(i, bool) and 0 <= i < bound for i in indices
    )
    if not valid or len(set(indices)) != len(indices):
        raise ValueError(
            f"model {model.name!r}: {attribute}: expected distinct indices into the {what} "
            f"(0 .. {bound - 1}), got {value!r}"
        )
    return indices


def check_model(model: ControlModel, dt: float | None = None) -> None:
    """Checks that ``model``'s attributes and equations fit together; ValueError naming the part
    that does not.

    Checked: the sizes of the names, the parameter layout and the index attributes; the sizes and
    finiteness of the defaults; with the default weighted-sum costs, one feature per weight;
    the prior variances of :meth:`ControlModel.unmeasured_start_variance` and
    ``max_horizon_seconds``; and, with ``dt``, that ``discrete_dynamics`` returns n finite
    numbers at the defaults. The
    solvers, the estimator, the agent and the plant call it, so a mistake in a user's model is
    reported by name before anything is derived from it.
    """
    if not isinstance(model, ControlModel):
        raise TypeError(f"model: expected a ControlModel, got {type(model).__name__}")
    name = getattr(model, "name", None)
    if not (isinstance(name, str) and name):
        raise ValueError(f"model {type(model).__name__}: name: expected a non-empty string, got {name!r}")
    for attribute in ("state_names", "input_names"):
        names = getattr(model, attribute, None)
        if not (isinstance(names, (tuple, list)) and names and all(isinstance(n, str) for n in names)):
            raise ValueError(
                f"model {name!r}: {attribute}: expected a non-empty tuple of strings, got {names!r}"
            )
    if not isinstance(getattr(model, "parameter_layout", None), ParameterLayout):
        raise ValueError(f"model {name!r}: parameter_layout: expected a ParameterLayout")
    n, m, s = model.state_size, model.input_size, model.parameter_size
    if model.goal_size == 0:
        raise ValueError(f"model {name!r}: parameter_layout: the goal block is empty")
    goal_positions = _indices(model, "goal_position_indices", model.goal_size, "goal block")
    positions = _indices(model, "position_state_indices", n, "state")
    if len(positions) != len(goal_positions):
        raise ValueError(
            f"model {name!r}: position_state_indices: expected one state entry per goal position entry "
            f"({len(goal_positions)}), got {len(positions)}"
        )
    velocities = _indices(model, "velocity_state_indices", n, "state")
    if velocities and (len(velocities) != len(positions) or set(velocities) & set(positions)):
        raise ValueError(
            f"model {name!r}: velocity_state_indices: expected () or one entry per position entry "
            f"({len(positions)}), none of them a position entry, got {velocities!r}"
        )
    unit = getattr(model, "position_unit", None)
    if not (isinstance(unit, str) and unit):
        raise ValueError(f"model {name!r}: position_unit: expected a non-empty string, got {unit!r}")
    port = getattr(model, "input_port_name", None)
    if not (isinstance(port, str) and port):
        raise ValueError(f"model {name!r}: input_port_name: expected a non-empty string, got {port!r}")
    theta = _finite_numbers(model.default_theta(), s, f"model {name!r}: default_theta()")
    x = _finite_numbers(model.default_initial_state(), n, f"model {name!r}: default_initial_state()")
    u = _finite_numbers(model.nominal_input(theta), m, f"model {name!r}: nominal_input()")
    _finite_numbers(model.default_goal_guess(), model.goal_size, f"model {name!r}: default_goal_guess()")
    given = model.unmeasured_start_variance()
    if np.asarray(given).dtype.kind not in "iuf":
        raise ValueError(f"model {name!r}: unmeasured_start_variance(): expected {n} numbers, got {given!r}")
    variance = _finite_numbers(given, n, f"model {name!r}: unmeasured_start_variance()")
    if not np.all(variance > 0):
        raise ValueError(
            f"model {name!r}: unmeasured_start_variance(): expected positive variances, "
            f"got {variance.tolist()}"
        )
    limit = getattr(model, "max_horizon_seconds", None)
    if limit is not None and not (is_real(limit) and np.isfinite(limit) and limit > 0):
        raise ValueError(
            f"model {name!r}: max_horizon_seconds: expected None or a positive number, got {limit!r}"
        )
    _, w_r, w_f, goal = model.parameter_layout.split(theta)
    checks = (
        ("running_cost", "running_features", lambda: model.running_features(x, u, goal), w_r),
        ("final_cost", "final_features", lambda: model.final_features(x, goal), w_f),
    )
    for cost, features, evaluate, weights in checks:
        if getattr(type(model), cost) is getattr(ControlModel, cost):
            count = np.size(evaluate())
            if count != weights.size:
                block = "running_weights" if cost == "running_cost" else "final_weights"
                raise ValueError(
                    f"model {name!r}: {features} returned {count} entries, expected one per entry of "
                    f"the {block} block ({weights.size})"
                )
    if dt is None:
        return
    at_defaults = "at the default state, nominal input and default theta"
    if type(model).discrete_dynamics is ControlModel.discrete_dynamics:
        p = theta[model.parameter_layout.slices["dynamics"]]
        rate = np.asarray(model.continuous_dynamics(x, u, p), dtype=float)
        if rate.shape != (n,):
            raise ValueError(
                f"model {name!r}: continuous_dynamics {at_defaults}: expected {n} numbers (one per "
                f"state entry), got shape {rate.shape}"
            )
    step = np.asarray(model.discrete_dynamics(x, u, theta, dt), dtype=float)
    if step.shape != (n,) or not np.all(np.isfinite(step)):
        raise ValueError(
            f"model {name!r}: discrete_dynamics {at_defaults}: expected {n} finite numbers, got "
            f"{step.tolist()}"
        )
