"""Scenarios: what is simulated and how the estimator is set up.

A :class:`Scenario` is a frozen, validated description of one run: the agent's model and true
parameters, its goal schedule, the observation noise, the estimator's initial guess and filter
settings. It reads and writes the scenario file (JSON, unknown keys are an error; the format is
in docs/scenarios.md and docs/scenario.schema.json) and resolves itself into the numpy objects
the simulation code needs.

Every validation failure raises :class:`ScenarioError` whose message starts with the path of the
offending field, e.g. ``"noise.sigma: expected a number >= 0, got -1"``.

The reference scenarios of the paper's reproduction (``"r2"``, ``"r3"``, ``"r4"``) and ``"r2-noisy"``
(R2 with normal noise 0.05 on every observed entry; not one of the paper's) are available by name
through :func:`reference_scenario`, :data:`REFERENCE_SCENARIOS` and :func:`load_scenario`. They
use the paper's residual convention; reproduce the reference code's numbers with
``reference_scenario("r2").with_overrides(residual_convention="reference-code")``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from oip_drake.adaptive_memory import AdaptiveMemory, memory_json
from oip_drake.agent import normalise_goal_schedule
from oip_drake.estimator import RESIDUAL_CONVENTIONS, START_STATES, FilterSettings
from oip_drake.measurement import MEASUREMENT_NAMES, measurement_indices, on_measured_entries
from oip_drake.model import ControlModel
from oip_drake.models import get_model
from oip_drake.start_boost import MAX_FACTOR, StartProcessBoost
from oip_drake.validation import SEED_LIMIT

NOISE_KINDS = ("normal", "uniform")

#: Defaults of a scenario file (those of the noise-free reference scenarios).
DEFAULT_DT = 0.15
DEFAULT_P0 = 1e-7
DEFAULT_P0_GOAL_POSITION = 1e-4
DEFAULT_R = 1e-7
DEFAULT_Q = 0.0
DEFAULT_FLOOR = 1e-8

#: The largest magnitude accepted for states, goals, parameters, noise levels and covariance
#: entries: far beyond any physical value in these models, and small enough that squares and
#: products of such numbers stay finite in double precision.
MAX_MAGNITUDE = 1e6
#: Memory a run may plan for, as a fraction of the memory available when the scenario is checked.
MEMORY_FRACTION = 0.5


class ScenarioError(ValueError):
    """An invalid scenario; the message starts with the path of the offending field."""


# --- validation helpers ---------------------------------------------------------------------------


def _describe(value: Any) -> str:
    """A short JSON-flavoured description of ``value`` for error messages."""
    if value is None:
        return "null"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, Mapping):
        return "an object"
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    if isinstance(value, (list, tuple)):
        return f"a list of {len(value)}"
    try:
        text = repr(value)
    except Exception:
        text = f"a {type(value).__name__}"
    return text if len(text) <= 60 else text[:57] + "..."


def _fail(path: str, message: str) -> ScenarioError:
    return ScenarioError(f"{path}: {message}")


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _number(
    value: Any,
    path: str,
    *,
    minimum: float | None = None,
    positive: bool = False,
    below: float | None = None,
    largest: float | None = None,
) -> float:
    """A finite float; ``minimum`` is inclusive, ``positive`` means > 0, ``below`` is exclusive,
    ``largest`` bounds the magnitude (inclusive)."""
    if positive:
        requirement = "a number > 0"
    elif minimum is not None and below is not None:
        requirement = f"a number in [{minimum:g}, {below:g})"
    elif minimum is not None:
        requirement = f"a number >= {minimum:g}"
    else:
        requirement = "a finite number"
    if not _is_number(value):
        raise _fail(path, f"expected {requirement}, got {_describe(value)}")
    try:
        number = float(value)
    except (OverflowError, ValueError, TypeError):
        raise _fail(path, f"expected {requirement}, got {_describe(value)}") from None
    if not math.isfinite(number):
        finite = "" if requirement == "a finite number" else " (finite)"
        raise _fail(path, f"expected {requirement}{finite}, got {_describe(value)}")
    if (
        (positive and not number > 0)
        or (minimum is not None and number < minimum)
        or (below is not None and number >= below)
    ):
        raise _fail(path, f"expected {requirement}, got {_describe(value)}")
    if largest is not None and abs(number) > largest:
        raise _fail(path, f"expected a magnitude <= {largest:g}, got {_describe(value)}")
    return number


def _integer(value: Any, path: str, minimum: int, below: int | None = None) -> int:
    """``value`` as an int >= ``minimum`` (and < ``below`` if given), else ScenarioError."""
    if not _is_integer(value) or value < minimum:
        raise _fail(path, f"expected an integer >= {minimum}, got {_describe(value)}")
    if below is not None and value >= below:
        raise _fail(path, f"expected an integer below {below}, got {_describe(value)}")
    return int(value)


def _sequence(value: Any, path: str, what: str) -> Sequence:
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise _fail(path, f"expected {what}, got an array of shape {value.shape}")
        return list(value)
    if not isinstance(value, (list, tuple)):
        raise _fail(path, f"expected {what}, got {_describe(value)}")
    return value


def _vector(
    value: Any,
    path: str,
    sizes: Sequence[int] | None = None,
    *,
    minimum: float | None = None,
    positive: bool = False,
    largest: float | None = MAX_MAGNITUDE,
) -> tuple[float, ...]:
    """A tuple of finite floats of magnitude <= ``largest`` whose length is one of ``sizes`` (any
    length if None)."""
    if sizes is None:
        what = "a list of numbers"
    else:
        what = " or ".join(str(size) for size in sizes) + " numbers"
    entries = _sequence(value, path, what)
    if sizes is not None and len(entries) not in sizes:
        raise _fail(path, f"expected {what}, got {len(entries)}")
    return tuple(
        _number(entry, f"{path}[{i}]", minimum=minimum, positive=positive, largest=largest)
        for i, entry in enumerate(entries)
    )


def _choice(value: Any, path: str, choices: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in choices:
        known = ", ".join(repr(choice) for choice in choices)
        raise _fail(path, f"expected one of {known}, got {_describe(value)}")
    return value


def _mapping(value: Any, path: str, known: Sequence[str], required: Sequence[str] = ()) -> Mapping:
    if not isinstance(value, Mapping):
        raise _fail(path, f"expected a JSON object, got {_describe(value)}")
    for key in value:
        if key not in known:
            raise _fail(path, f"unknown key {key!r} (known: {', '.join(known)})")
    for key in required:
        if key not in value:
            raise _fail(path, f"missing required key {key!r}")
    return value


def _set(instance: Any, name: str, value: Any) -> None:
    object.__setattr__(instance, name, value)


# --- the parts of a scenario ----------------------------------------------------------------------


@dataclass(frozen=True)
class NoiseSpec:
    """Observation noise: ``normal`` with standard deviation ``sigma``, or ``uniform`` on
    [-sigma, sigma] (``sigma`` is the half-width; the JSON key stays ``"sigma"``).

    Args:
        kind: "normal" or "uniform".
        sigma: the standard deviation or half-width, >= 0, on every measured entry.
        seed: the noise seed; the sample of step k is drawn from a generator seeded with (seed, k).
        first_step: the first noisy sample; the observations before it are exact (1: the agent's
            initial state is known, as in the authors' noise study).
    """

    kind: str = "normal"
    sigma: float = 0.0
    seed: int = 0
    first_step: int = 0

    KEYS = ("kind", "sigma", "seed", "first_step")

    def __post_init__(self) -> None:
        _set(self, "kind", _choice(self.kind, "noise.kind", NOISE_KINDS))
        _set(self, "sigma", _number(self.sigma, "noise.sigma", minimum=0.0, largest=MAX_MAGNITUDE))
        _set(self, "seed", _integer(self.seed, "noise.seed", 0, below=SEED_LIMIT))
        _set(self, "first_step", _integer(self.first_step, "noise.first_step", 0))

    @classmethod
    def from_dict(cls, data: Any) -> NoiseSpec:
        """The noise of a scenario file's ``"noise"`` object ``data``; raises ScenarioError."""
        data = _mapping(data, "noise", cls.KEYS)
        return cls(**{key: data[key] for key in cls.KEYS if key in data})

    def to_dict(self) -> dict:
        """The ``"noise"`` object of a scenario file."""
        result = {"kind": self.kind, "sigma": self.sigma, "seed": self.seed}
        if self.first_step:
            result["first_step"] = self.first_step
        return result


@dataclass(frozen=True)
class InitialGuessSpec:
    """The estimator's initial theta: either the whole ``theta``, or the true non-goal entries
    scaled by ``1 + relative_spread * 2 * (U - 0.5)`` (U uniform on [0, 1), drawn from
    ``np.random.default_rng(seed)``) with the goal guess ``goal`` (position entries only or the
    full goal; None means the model's default goal guess).

    Args:
        theta: the whole initial theta (s numbers), or None.
        relative_spread: r in [0, 1), the relative spread of the non-goal entries.
        seed: the seed of the spread.
        goal: the initial goal guess, or None.
    """

    theta: tuple[float, ...] | None = None
    relative_spread: float = 0.0
    seed: int = 0
    goal: tuple[float, ...] | None = None

    KEYS = ("theta", "relative_spread", "seed", "goal")

    def __post_init__(self) -> None:
        if self.theta is not None:
            _set(self, "theta", _vector(self.theta, "initial_guess.theta"))
        _set(
            self,
            "relative_spread",
            _number(self.relative_spread, "initial_guess.relative_spread", minimum=0.0, below=1.0),
        )
        _set(self, "seed", _integer(self.seed, "initial_guess.seed", 0))
        if self.goal is not None:
            _set(self, "goal", _vector(self.goal, "initial_guess.goal"))
        if self.theta is not None and (
            self.relative_spread != 0.0 or self.seed != 0 or self.goal is not None
        ):
            raise _fail("initial_guess", "give either 'theta' or 'relative_spread'/'seed'/'goal', not both")

    @classmethod
    def from_dict(cls, data: Any) -> InitialGuessSpec:
        """The guess of a scenario file's ``"initial_guess"`` object ``data``; raises ScenarioError."""
        data = _mapping(data, "initial_guess", cls.KEYS)
        if "theta" in data and data["theta"] is None:
            raise _fail("initial_guess.theta", "expected a list of numbers, got null (leave the key out)")
        if "theta" in data and len(data) > 1:
            others = ", ".join(repr(key) for key in data if key != "theta")
            raise _fail("initial_guess", f"give either 'theta' or {others}, not both")
        return cls(**{key: data[key] for key in cls.KEYS if key in data})

    def to_dict(self) -> dict:
        """The ``"initial_guess"`` object of a scenario file."""
        if self.theta is not None:
            return {"theta": list(self.theta)}
        result: dict[str, Any] = {"relative_spread": self.relative_spread, "seed": self.seed}
        if self.goal is not None:
            result["goal"] = list(self.goal)
        return result


def _scalar_or_vector(value: Any, path: str, *, positive: bool) -> float | tuple[float, ...]:
    if isinstance(value, (list, tuple, np.ndarray)):
        return _vector(value, path, minimum=None if positive else 0.0, positive=positive)
    return _number(value, path, minimum=None if positive else 0.0, positive=positive, largest=MAX_MAGNITUDE)


@dataclass(frozen=True)
class FilterSpec:
    """Filter settings of a scenario: P0, R, Q and the floor (see docs/method.md).

    ``P0`` is a scalar (P0 I) or the diagonal of P0 (s numbers); ``P0_goal_position`` replaces the
    entries of the goal's position (None: no replacement; it must be None when ``P0`` is a list,
    and in a file it defaults to null then). ``R`` is a scalar (R I) or the diagonal of R
    (n numbers, all > 0). ``Q`` is the scalar of Q = Q I and ``Q_goal_position`` replaces it on
    the goal's position entries (a random walk of the goal per step; 0: a constant goal; None,
    the default: Q there too plus the estimator's default walk,
    ``FilterSettings.goal_random_walk``); ``floor`` the lower bound of the non-goal
    entries and ``relative_floor`` the fraction of their initial guesses below which they are not
    moved either (None, the default: the estimator's default for the residual convention).
    ``R_start`` is the start state's noise covariance (``start_noise_covariance``), like
    ``R`` a scalar or the diagonal; None (the default) means R. ``Q_start`` is the start state's
    drift per window shift (``start_process_covariance``) on the measured entries, a scalar or
    the diagonal (>= 0; 0 on the entries not measured); None (the default) means ``R_start``.
    ``start_hypothesis_steps`` is the number of steps over which the model's other start-state
    hypotheses run beside the observed one (``FilterSettings.start_hypothesis_steps``; 0: none);
    None (the default) means the estimator's default, 10. ``start_process_boost`` raises Q_xi
    for a few steps after the agent changes course (``FilterSettings.start_process_boost``): in a
    file ``true`` (the default settings) or an object with some of ``threshold``, ``history``,
    ``scale``, ``steps``, ``smooth_scale`` (in [0, 1]; null: Q_xi not reduced while the
    innovations are smooth) and ``smooth_ratio``; None or ``false`` (the default): no boost.
    """

    P0: float | tuple[float, ...] = DEFAULT_P0
    P0_goal_position: float | None = DEFAULT_P0_GOAL_POSITION
    R: float | tuple[float, ...] = DEFAULT_R
    Q: float = DEFAULT_Q
    floor: float = DEFAULT_FLOOR
    R_start: float | tuple[float, ...] | None = None
    relative_floor: float | None = None
    Q_start: float | tuple[float, ...] | None = None
    start_hypothesis_steps: int | None = None
    start_process_boost: StartProcessBoost | None = None
    Q_goal_position: float | None = None

    KEYS = (
        "P0", "P0_goal_position", "R", "Q", "floor", "R_start", "relative_floor", "Q_start",
        "start_hypothesis_steps", "start_process_boost", "Q_goal_position",
    )  # fmt: skip

    def __post_init__(self) -> None:
        _set(self, "P0", _scalar_or_vector(self.P0, "filter.P0", positive=False))
        if self.P0_goal_position is not None:
            if isinstance(self.P0, tuple):
                raise _fail(
                    "filter.P0_goal_position",
                    "must be null when filter.P0 is a list (the list gives every diagonal entry)",
                )
            _set(
                self,
                "P0_goal_position",
                _number(self.P0_goal_position, "filter.P0_goal_position", minimum=0.0, largest=MAX_MAGNITUDE),
            )
        _set(self, "R", _scalar_or_vector(self.R, "filter.R", positive=True))
        _set(self, "Q", _number(self.Q, "filter.Q", minimum=0.0, largest=MAX_MAGNITUDE))
        if self.Q_goal_position is not None:
            walk = _number(self.Q_goal_position, "filter.Q_goal_position", minimum=0.0, largest=MAX_MAGNITUDE)
            _set(self, "Q_goal_position", walk)
        _set(self, "floor", _number(self.floor, "filter.floor", minimum=0.0, largest=MAX_MAGNITUDE))
        if self.relative_floor is not None:
            value = _number(self.relative_floor, "filter.relative_floor", minimum=0.0, below=1.0)
            _set(self, "relative_floor", value)
        if self.R_start is not None:
            _set(self, "R_start", _scalar_or_vector(self.R_start, "filter.R_start", positive=True))
        if self.Q_start is not None:
            _set(self, "Q_start", _scalar_or_vector(self.Q_start, "filter.Q_start", positive=False))
        if self.start_hypothesis_steps is not None:
            steps = _integer(self.start_hypothesis_steps, "filter.start_hypothesis_steps", minimum=0)
            _set(self, "start_hypothesis_steps", steps)
        _set(self, "start_process_boost", _start_process_boost(self.start_process_boost))

    @classmethod
    def from_dict(cls, data: Any) -> FilterSpec:
        """The settings of a scenario file's ``"filter"`` object ``data``; raises ScenarioError."""
        data = dict(_mapping(data, "filter", cls.KEYS))
        if "P0_goal_position" not in data and isinstance(data.get("P0"), (list, tuple)):
            data["P0_goal_position"] = None
        return cls(**{key: data[key] for key in cls.KEYS if key in data})

    def to_dict(self) -> dict:
        """The ``"filter"`` object of a scenario file."""

        def plain(value):
            return list(value) if isinstance(value, tuple) else value

        result = {
            "P0": plain(self.P0),
            "P0_goal_position": self.P0_goal_position,
            "R": plain(self.R),
            "Q": self.Q,
            "floor": self.floor,
        }
        if self.R_start is not None:
            result["R_start"] = plain(self.R_start)
        if self.relative_floor is not None:
            result["relative_floor"] = self.relative_floor
        if self.Q_start is not None:
            result["Q_start"] = plain(self.Q_start)
        if self.start_hypothesis_steps is not None:
            result["start_hypothesis_steps"] = self.start_hypothesis_steps
        if self.start_process_boost is not None:
            result["start_process_boost"] = self.start_process_boost.to_dict()
        if self.Q_goal_position is not None:
            result["Q_goal_position"] = self.Q_goal_position
        return result


def _start_process_boost(value: Any) -> StartProcessBoost | None:
    """A scenario's ``filter.start_process_boost`` (None, a bool, an object or the settings)."""
    path = "filter.start_process_boost"
    if value is None or isinstance(value, StartProcessBoost):
        return value
    if isinstance(value, (bool, np.bool_)):
        return StartProcessBoost() if value else None
    fields = ("threshold", "history", "scale", "steps", "smooth_scale", "smooth_ratio")
    data = _mapping(value, path, fields)
    checked = {}
    for name in ("threshold", "scale", "smooth_ratio"):
        if name in data:
            checked[name] = _number(data[name], f"{path}.{name}", positive=True, largest=MAX_FACTOR)
    if "smooth_scale" in data:
        smooth_scale = data["smooth_scale"]
        if smooth_scale is not None and not (_is_number(smooth_scale) and 0 <= smooth_scale <= 1):
            expected = f"expected null or a number in [0, 1], got {_describe(smooth_scale)}"
            raise _fail(f"{path}.smooth_scale", expected)
        checked["smooth_scale"] = None if smooth_scale is None else float(smooth_scale)
    for name, least in (("history", 2), ("steps", 1)):
        if name in data:
            checked[name] = _integer(data[name], f"{path}.{name}", minimum=least)
    return StartProcessBoost(**checked)


def _part(value: Any, cls: type, path: str):
    if isinstance(value, cls):
        return value
    if isinstance(value, Mapping):
        return cls.from_dict(value)
    raise _fail(path, f"expected a JSON object, got {_describe(value)}")


# --- the scenario ---------------------------------------------------------------------------------

_SCENARIO_KEYS = (
    "name",
    "model",
    "dt",
    "horizon",
    "memory",
    "initial_state",
    "true_theta",
    "goal_schedule",
    "noise",
    "initial_guess",
    "filter",
    "residual_convention",
    "measurement",
    "start_state",
)
_REQUIRED_KEYS = ("horizon", "memory", "goal_schedule")


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """One run, as in a scenario file (keyword-only constructor; the keys of docs/scenarios.md).

    ``goal_schedule`` is a tuple of ``(step, goal)`` with ``goal`` a tuple of either the goal's
    position entries (3 numbers for the quadrotor) or the full goal; the first step is 0, steps
    increase strictly and stay below ``horizon``. ``memory`` is T_m, None for the
    full-horizon OCIL baseline, or adaptive (an :class:`~oip_drake.adaptive_memory.AdaptiveMemory`;
    "adaptive" or ``{"adaptive": {settings}}`` in a file). ``initial_state`` / ``true_theta``
    None mean the model's defaults (the goal entries of ``true_theta`` are ignored: the goal
    comes from the schedule).

    Construction (also through :meth:`with_overrides` and :meth:`from_dict`) validates and
    normalises every field (numbers to float, lists to tuples) and raises :class:`ScenarioError`.

    Args:
        name: names the default output folder.
        model: a registered model name.
        dt: the sample period (s), within the model's ``dt_range``.
        horizon: T, the agent's final time in steps (>= 2; checked against free memory).
        memory: T_m in steps, None for the full horizon, or "adaptive" / an ``AdaptiveMemory``.
        initial_state: the agent's start state, or None for the model's.
        true_theta: the agent's true theta, or None for the model's.
        goal_schedule: ((step, goal), ...) as above.
        noise: a :class:`NoiseSpec` (or its dict).
        initial_guess: an :class:`InitialGuessSpec` (or its dict).
        filter: a :class:`FilterSpec` (or its dict).
        residual_convention: "paper" or "reference-code".
        measurement: "full", "position", "xy" or a tuple of state indices.
        start_state: where each OCP starts, "estimated" (the default) or "observed".
    """

    name: str = "scenario"
    model: str = "quadrotor"
    dt: float = DEFAULT_DT
    horizon: int
    memory: int | AdaptiveMemory | None
    initial_state: tuple[float, ...] | None = None
    true_theta: tuple[float, ...] | None = None
    goal_schedule: tuple[tuple[int, tuple[float, ...]], ...]
    noise: NoiseSpec = field(default_factory=NoiseSpec)
    initial_guess: InitialGuessSpec = field(default_factory=InitialGuessSpec)
    filter: FilterSpec = field(default_factory=FilterSpec)
    residual_convention: str = "paper"
    measurement: str | tuple[int, ...] = "full"
    start_state: str = "estimated"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise _fail("name", f"expected a string, got {_describe(self.name)}")
        if not self.name or self.name.startswith(".") or any(sep in self.name for sep in "/\\"):
            # The name is the default output folder's: out/<name>.
            raise _fail(
                "name", f"expected a folder name (no '/' or '\\', not starting with '.'), got {self.name!r}"
            )
        if not isinstance(self.model, str):
            raise _fail("model", f"expected a model name (string), got {_describe(self.model)}")
        model = self._get_model(self.model)
        n, s = model.state_size, model.parameter_size
        goal_sizes = _goal_sizes(model)
        _set(self, "dt", _dt(self.dt, model))
        _set(self, "horizon", _integer(self.horizon, "horizon", 2))
        check_run_memory(model, self.horizon)
        _set(self, "memory", _memory(self.memory))
        if self.initial_state is not None:
            _set(self, "initial_state", _vector(self.initial_state, "initial_state", (n,)))
        if self.true_theta is not None:
            _set(self, "true_theta", _vector(self.true_theta, "true_theta", (s,)))
            _check_physical(model, self.true_theta, "true_theta", self.initial_state, self.dt)
        _set(self, "goal_schedule", self._validated_schedule(goal_sizes))
        _set(self, "noise", _part(self.noise, NoiseSpec, "noise"))
        guess = _part(self.initial_guess, InitialGuessSpec, "initial_guess")
        if guess.theta is not None and len(guess.theta) != s:
            raise _fail("initial_guess.theta", f"expected {s} numbers, got {len(guess.theta)}")
        if guess.theta is not None:
            _check_physical(model, guess.theta, "initial_guess.theta", self.initial_state, self.dt)
        if guess.goal is not None and len(guess.goal) not in goal_sizes:
            raise _fail(
                "initial_guess.goal",
                f"expected {' or '.join(map(str, goal_sizes))} numbers, got {len(guess.goal)}",
            )
        _set(self, "initial_guess", guess)
        spec = _part(self.filter, FilterSpec, "filter")
        if isinstance(spec.P0, tuple) and len(spec.P0) != s:
            raise _fail("filter.P0", f"expected a number or {s} numbers, got {len(spec.P0)}")
        _set(self, "measurement", _measurement(self.measurement, model))
        measured = len(measurement_indices(model, self.measurement))
        for name in ("R", "R_start", "Q_start"):
            value = getattr(spec, name)
            if isinstance(value, tuple) and len(value) != measured:
                raise _fail(
                    f"filter.{name}",
                    f"expected a number or {measured} numbers (the measurement's size), got {len(value)}",
                )
        _set(self, "filter", spec)
        _set(
            self,
            "residual_convention",
            _choice(self.residual_convention, "residual_convention", RESIDUAL_CONVENTIONS),
        )
        _set(self, "start_state", _choice(self.start_state, "start_state", START_STATES))
        if isinstance(self.memory, AdaptiveMemory) and self.residual_convention != "paper":
            raise _fail("memory", 'adaptive memory needs residual_convention "paper"')
        if self.noise.sigma > 0 and self.noise.first_step >= self.horizon:
            raise _fail(
                "noise.first_step",
                f"expected a step < horizon ({self.horizon}): from it on the observations are noisy, "
                f"got {self.noise.first_step}",
            )

    @staticmethod
    def _get_model(name: str) -> ControlModel:
        try:
            return get_model(name)
        except ValueError as error:
            message = str(error)
            raise ScenarioError(message if message.startswith("model:") else f"model: {message}") from None

    def _validated_schedule(self, goal_sizes: tuple[int, ...]) -> tuple[tuple[int, tuple[float, ...]], ...]:
        entries = _sequence(self.goal_schedule, "goal_schedule", "a list of {step, goal} entries")
        if len(entries) == 0:
            raise _fail("goal_schedule", "expected at least one entry (the goal at step 0)")
        schedule = []
        for i, entry in enumerate(entries):
            path = f"goal_schedule[{i}]"
            if isinstance(entry, Mapping):
                _mapping(entry, path, ("step", "goal"), required=("step", "goal"))
                step, goal = entry["step"], entry["goal"]
            elif isinstance(entry, (list, tuple)) and len(entry) == 2:
                step, goal = entry
            else:
                raise _fail(
                    path, f"expected an object {{'step': ..., 'goal': [...]}}, got {_describe(entry)}"
                )
            step = _integer(step, f"{path}.step", 0)
            if i == 0 and step != 0:
                raise _fail(f"{path}.step", f"the first entry must be at step 0, got {step}")
            if i > 0 and step <= schedule[-1][0]:
                raise _fail(
                    f"{path}.step", f"expected steps strictly increasing, got {step} after {schedule[-1][0]}"
                )
            if step >= self.horizon:
                raise _fail(f"{path}.step", f"expected a step < horizon ({self.horizon}), got {step}")
            schedule.append((step, _vector(goal, f"{path}.goal", goal_sizes)))
        return tuple(schedule)

    # --- JSON -------------------------------------------------------------------------------

    @classmethod
    def from_dict(cls, data: Any) -> Scenario:
        """The scenario of a parsed scenario file ``data`` (a dict); raises ScenarioError."""
        data = _mapping(data, "scenario", _SCENARIO_KEYS, required=_REQUIRED_KEYS)
        schedule = data["goal_schedule"]
        if isinstance(schedule, list):
            for i, entry in enumerate(schedule):
                if not isinstance(entry, Mapping):
                    raise _fail(
                        f"goal_schedule[{i}]",
                        f'expected an object {{"step": ..., "goal": [...]}}, got {_describe(entry)}',
                    )
        return cls(**{key: data[key] for key in _SCENARIO_KEYS if key in data})

    def to_dict(self) -> dict:
        """Plain JSON (dicts, lists, str, int, float, None); ``from_dict(s.to_dict()) == s``."""
        result: dict[str, Any] = {
            "name": self.name,
            "model": self.model,
            "dt": self.dt,
            "horizon": self.horizon,
            "memory": memory_json(self.memory),
        }
        if self.initial_state is not None:
            result["initial_state"] = list(self.initial_state)
        if self.true_theta is not None:
            result["true_theta"] = list(self.true_theta)
        result["goal_schedule"] = [{"step": step, "goal": list(goal)} for step, goal in self.goal_schedule]
        result["noise"] = self.noise.to_dict()
        result["initial_guess"] = self.initial_guess.to_dict()
        result["filter"] = self.filter.to_dict()
        result["residual_convention"] = self.residual_convention
        if self.start_state != "estimated":
            result["start_state"] = self.start_state
        if self.measurement != "full":
            result["measurement"] = (
                self.measurement if isinstance(self.measurement, str) else list(self.measurement)
            )
        return result

    def to_json(self) -> str:
        """The scenario file's text (indented JSON)."""
        return json.dumps(self.to_dict(), indent=2, allow_nan=False) + "\n"

    def with_overrides(self, **fields: Any) -> Scenario:
        """A copy with ``fields`` replaced, validated again (nested parts may be given as dicts)."""
        unknown = [key for key in fields if key not in _SCENARIO_KEYS]
        if unknown:
            raise _fail("scenario", f"unknown field {unknown[0]!r} (known: {', '.join(_SCENARIO_KEYS)})")
        return dataclasses.replace(self, **fields)

    # --- resolution into what the simulation needs ------------------------------------------

    def model_instance(self) -> ControlModel:
        """A new instance of the scenario's model."""
        return get_model(self.model)

    def _model(self, model: ControlModel | None) -> ControlModel:
        return self.model_instance() if model is None else model

    def true_theta_array(self, model: ControlModel | None = None) -> np.ndarray:
        """The agent's true theta (s,); its goal entries are the model's default, not the schedule's."""
        model = self._model(model)
        if self.true_theta is None:
            return np.array(model.default_theta(), dtype=float)
        return np.array(self.true_theta, dtype=float)

    def initial_state_array(self, model: ControlModel | None = None) -> np.ndarray:
        """The agent's start state (n,); ``model`` is an instance of the scenario's model to reuse
        (None: a new one), as for the other methods below."""
        model = self._model(model)
        if self.initial_state is None:
            return np.array(model.default_initial_state(), dtype=float)
        return np.array(self.initial_state, dtype=float)

    def goal_schedule_full(self, model: ControlModel | None = None) -> list[tuple[int, np.ndarray]]:
        """[(step, full goal vector), ...] via :func:`oip_drake.agent.normalise_goal_schedule`
        (``model``: as for :meth:`initial_state_array`)."""
        model = self._model(model)
        return normalise_goal_schedule(model, [(step, np.array(goal)) for step, goal in self.goal_schedule])

    def initial_theta(self, model: ControlModel | None = None) -> np.ndarray:
        """The estimator's initial theta (s,), see :class:`InitialGuessSpec` (``model``: as for
        :meth:`initial_state_array`)."""
        model = self._model(model)
        guess = self.initial_guess
        if guess.theta is not None:
            return np.array(guess.theta, dtype=float)
        layout = model.parameter_layout
        theta = self.true_theta_array(model)
        mask = layout.non_goal_mask
        uniform = np.random.default_rng(guess.seed).uniform(size=int(mask.sum()))
        theta[mask] = theta[mask] * (1.0 + guess.relative_spread * 2.0 * (uniform - 0.5))
        return model.theta_with_goal(theta, expand_goal_guess(model, guess.goal))

    def measurement_indices(self, model: ControlModel | None = None) -> tuple[int, ...]:
        """The measured state indices (``measurement``: "full", "position", "xy" or indices;
        ``model``: as for :meth:`initial_state_array`)."""
        return measurement_indices(self._model(model), self.measurement)

    def filter_settings(self, model: ControlModel | None = None) -> FilterSettings:
        """The estimator's :class:`~oip_drake.estimator.FilterSettings` (full matrices; ``model``:
        as for :meth:`initial_state_array`)."""
        model = self._model(model)
        spec = self.filter
        settings = FilterSettings.from_scalars(
            model,
            P0=spec.P0 if not isinstance(spec.P0, tuple) else 0.0,
            P0_goal_position=spec.P0_goal_position,
            R=spec.R if not isinstance(spec.R, tuple) else 1.0,
            Q=spec.Q,
            floor=spec.floor,
            measurement_size=len(self.measurement_indices(model)),
            relative_floor=spec.relative_floor,
            Q_goal_position=spec.Q_goal_position,
        )
        if isinstance(spec.P0, tuple):
            settings = dataclasses.replace(settings, initial_covariance=np.diag(np.array(spec.P0)))
        if isinstance(spec.R, tuple):
            settings = dataclasses.replace(settings, measurement_covariance=np.diag(np.array(spec.R)))
        measured = self.measurement_indices(model)
        if spec.R_start is not None:
            diagonal = np.broadcast_to(np.array(spec.R_start, dtype=float), (len(measured),))
            settings = dataclasses.replace(settings, start_noise_covariance=np.diag(diagonal))
        if spec.Q_start is not None:
            diagonal = np.broadcast_to(np.array(spec.Q_start, dtype=float), (len(measured),))
            start_process = on_measured_entries(np.diag(diagonal), measured, model.state_size)
            settings = dataclasses.replace(settings, start_process_covariance=start_process)
        if spec.start_hypothesis_steps is not None:
            settings = dataclasses.replace(settings, start_hypothesis_steps=spec.start_hypothesis_steps)
        if spec.start_process_boost is not None:
            settings = dataclasses.replace(settings, start_process_boost=spec.start_process_boost)
        return settings


def _memory(value: Any) -> int | AdaptiveMemory | None:
    """The scenario's ``memory``: None, an integer >= 1, "adaptive", an ``AdaptiveMemory``, or
    ``{"adaptive": {field: value, ...}}`` (the fields of ``AdaptiveMemory``)."""
    if value is None or isinstance(value, AdaptiveMemory):
        return value
    if value == "adaptive":
        return AdaptiveMemory()
    if isinstance(value, Mapping):
        settings = _mapping(value, "memory", ("adaptive",), ("adaptive",))["adaptive"]
        if isinstance(settings, Mapping) and "goal_inflation" in settings:
            raise _fail(
                "memory.adaptive.goal_inflation",
                "renamed goal_variance, which is an absolute variance (the goal position's units "
                "squared, default 1), not a factor of P0: the old factor c is c times P0's "
                "goal-position variance",
            )
        known = tuple(AdaptiveMemory.__dataclass_fields__)
        settings = _mapping(settings, "memory.adaptive", known)
        try:
            return AdaptiveMemory(**settings)
        except ValueError as error:
            raise _fail("memory.adaptive", str(error)) from None
    if isinstance(value, str):
        raise _fail("memory", f'expected an integer >= 1, null or "adaptive", got {_describe(value)}')
    return _integer(value, "memory", 1)


def _measurement(value: Any, model: ControlModel) -> str | tuple[int, ...]:
    """A measurement name of MEASUREMENT_NAMES or a tuple of distinct state indices."""
    if isinstance(value, str):
        _choice(value, "measurement", MEASUREMENT_NAMES)
        return value
    entries = _sequence(
        value, "measurement", f"one of {', '.join(MEASUREMENT_NAMES)} or a list of state indices"
    )
    indices = tuple(_integer(entry, f"measurement[{i}]", 0) for i, entry in enumerate(entries))
    try:
        measurement_indices(model, indices)
    except ValueError as error:
        message = str(error)
        raise ScenarioError(
            message if message.startswith("measurement") else f"measurement: {message}"
        ) from None
    return indices


def _dt(value: Any, model: ControlModel) -> float:
    """The sample period, within the model's ``dt_range``."""
    try:
        return model.checked_dt(_number(value, "dt", positive=True))
    except ValueError as error:
        raise ScenarioError(str(error)) from None


def estimated_run_bytes(model: ControlModel, horizon: int) -> int:
    """A generous estimate of the memory one run of ``model`` over ``horizon`` steps needs (bytes).

    The solvers and PDP keep, per step, the derivative matrices of the dynamics and of the
    Hamiltonian with respect to state, input and theta, and the results keep the estimate, its
    variance and the trajectories: a few dozen (n + m) x (n + m + s) float64 blocks per step.
    """
    n, m, s = model.state_size, model.input_size, model.parameter_size
    return int(horizon) * 8 * 8 * (n + m) * (n + m + s)


def available_memory_bytes() -> int | None:
    """The memory available to new allocations (Linux ``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, OSError, ValueError):
        return None


def _check_physical(model: ControlModel, theta: Sequence[float], path: str, x0, dt: float) -> None:
    """Fails unless theta's non-goal entries (physical parameters and cost weights) are >= 0, as
    the estimator's floor assumes, and the model's dynamics are finite with them from the start
    state ``x0`` at the nominal input (a zero mass or inertia divides by zero)."""
    values = np.asarray(theta, dtype=float)
    labels = model.parameter_layout.labels
    for index in np.flatnonzero(model.parameter_layout.non_goal_mask):
        if not values[index] >= 0:
            raise _fail(
                f"{path}[{index}]",
                f"expected a number >= 0 ({labels[index]}: the physical parameters and weights are "
                f"not negative), got {values[index]:g}",
            )
    x0 = np.asarray(model.default_initial_state() if x0 is None else x0, dtype=float)
    try:
        with np.errstate(all="ignore"):
            step = np.asarray(
                model.discrete_dynamics(x0, model.nominal_input(values), values, dt), dtype=float
            )
    except (ArithmeticError, ValueError):
        step = np.array([np.nan])
    if not np.all(np.isfinite(step)):
        raise _fail(
            path,
            "the model's dynamics are not finite with these parameters (from the start state, at the "
            "nominal input): a zero mass or inertia?",
        )


def check_run_memory(model: ControlModel, horizon: int) -> None:
    """Fails (ScenarioError naming ``horizon``) on a horizon whose run of ``model`` would need
    more than :data:`MEMORY_FRACTION` of the free memory."""
    available = available_memory_bytes()
    needed = estimated_run_bytes(model, horizon)
    if available is not None and needed > MEMORY_FRACTION * available:
        raise _fail(
            "horizon",
            f"{horizon} steps would need about {needed / 2**30:.3g} GiB of memory, more than "
            f"{MEMORY_FRACTION:.0%} of the {available / 2**30:.3g} GiB available",
        )


def _goal_sizes(model: ControlModel) -> tuple[int, ...]:
    positions = len(model.goal_position_indices)
    return (positions,) if positions == model.goal_size else (positions, model.goal_size)


def expand_goal_guess(model: ControlModel, goal: Sequence[float] | None) -> np.ndarray:
    """The full initial goal guess: the model's default guess, with its position entries replaced
    when ``goal`` gives only those, or ``goal`` itself when it is the full goal."""
    full = np.array(model.default_goal_guess(), dtype=float)
    if goal is None:
        return full
    goal = np.array(goal, dtype=float).reshape(-1)
    if goal.shape[0] == model.goal_size:
        return goal
    if goal.shape[0] != len(model.goal_position_indices):
        raise _fail("initial_guess.goal", f"expected {' or '.join(map(str, _goal_sizes(model)))} numbers")
    full[list(model.goal_position_indices)] = goal
    return full


# --- reference scenarios -------------------------------------------------------------------------


def _reference(name: str, horizon: int, memory: int | None, schedule) -> Scenario:
    return Scenario(
        name=name,
        model="quadrotor",
        dt=0.15,
        horizon=horizon,
        memory=memory,
        goal_schedule=schedule,
        noise=NoiseSpec(kind="normal", sigma=0.0, seed=0),
        initial_guess=InitialGuessSpec(),
        filter=FilterSpec(P0=1e-7, P0_goal_position=1e-4, R=1e-7, Q=0.0, floor=1e-8),
        residual_convention="paper",
    )


_R3_SCHEDULE = ((0, (2.0, 10.0, 1.0)), (50, (10.0, 8.0, 1.0)), (80, (0.0, 5.0, 1.0)))

#: The reference scenarios, by short name (paper residual convention).
REFERENCE_SCENARIOS: dict[str, Scenario] = {
    "r2": _reference(
        "r2-two-switches", 100, 10, ((0, (2.0, 10.0, 1.0)), (20, (10.0, 5.0, 1.0)), (60, (10.0, 10.0, 1.0)))
    ),
    "r3": _reference("r3-full-horizon", 120, None, _R3_SCHEDULE),
    "r4": _reference("r4-shifting-horizon", 120, 10, _R3_SCHEDULE),
    # R2 seen through a noisy state estimate: normal noise 0.05 on every entry, R the true variance.
    "r2-noisy": dataclasses.replace(
        _reference(
            "r2-noisy", 100, 10, ((0, (2.0, 10.0, 1.0)), (20, (10.0, 5.0, 1.0)), (60, (10.0, 10.0, 1.0)))
        ),
        noise=NoiseSpec(kind="normal", sigma=0.05, seed=0),
        filter=FilterSpec(P0=1e-7, P0_goal_position=1.0, R=0.0025, Q=0.0, floor=1e-8),
    ),
}


def reference_scenario(name: str) -> Scenario:
    """The reference scenario ``name``: "r2", "r3", "r4" or "r2-noisy" (any case) or its full name."""
    if isinstance(name, str):
        key = name.strip().lower()
        if key in REFERENCE_SCENARIOS:
            return REFERENCE_SCENARIOS[key]
        for scenario in REFERENCE_SCENARIOS.values():
            if scenario.name == key:
                return scenario
    known = ", ".join(REFERENCE_SCENARIOS)
    raise _fail("scenario", f"unknown reference scenario {_describe(name)} (known: {known})")


def _is_reference_name(name: str) -> bool:
    key = name.strip().lower()
    return key in REFERENCE_SCENARIOS or any(s.name == key for s in REFERENCE_SCENARIOS.values())


# --- files ----------------------------------------------------------------------------------------


def _reject_duplicates(pairs):
    result = {}
    for key, value in pairs:
        if key in result:
            raise ScenarioError(f"duplicate key {key!r} in a JSON object")
        result[key] = value
    return result


def load_scenario(path_or_name: str | os.PathLike) -> Scenario:
    """A reference scenario by name ("r2", "r3", "r4", "r2-noisy") or the scenario file at a path.

    Args:
        path_or_name: a reference name or the path of a scenario file.

    A reference name wins over a file of the same name (write "./r2" for such a file).
    Raises ScenarioError for a missing or unreadable file, invalid JSON (both naming the file) or
    an invalid scenario (the message starts with the field and ends with the file).
    """
    if isinstance(path_or_name, str) and _is_reference_name(path_or_name):
        return reference_scenario(path_or_name)
    if not isinstance(path_or_name, (str, os.PathLike)):
        raise _fail("scenario", f"expected a reference name or a file path, got {_describe(path_or_name)}")
    path = Path(path_or_name)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a byte-order mark, as some editors write, is fine
    except FileNotFoundError:
        known = ", ".join(REFERENCE_SCENARIOS)
        raise ScenarioError(
            f"{path}: no such scenario file (nor a reference scenario name: {known})"
        ) from None
    except (OSError, UnicodeDecodeError) as error:
        raise ScenarioError(f"{path}: cannot read the scenario file: {error}") from None
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicates)
    except json.JSONDecodeError as error:
        raise ScenarioError(
            f"{path}: invalid JSON at line {error.lineno} column {error.colno}: {error.msg}"
        ) from None
    except ScenarioError as error:
        raise ScenarioError(f"{path}: {error}") from None
    except (ValueError, RecursionError) as error:
        raise ScenarioError(f"{path}: invalid JSON: {error}") from None
    try:
        return Scenario.from_dict(data)
    except ScenarioError as error:
        raise ScenarioError(f"{error} (in {path})") from None


def save_scenario(scenario: Scenario, path: str | os.PathLike) -> Path:
    """Writes ``scenario`` as a scenario file (plain JSON) and returns the path."""
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a Scenario, got {type(scenario).__name__}")
    path = Path(path)
    path.write_text(scenario.to_json(), encoding="utf-8")
    return path


__all__ = [
    "NOISE_KINDS",
    "REFERENCE_SCENARIOS",
    "FilterSpec",
    "InitialGuessSpec",
    "NoiseSpec",
    "Scenario",
    "ScenarioError",
    "expand_goal_guess",
    "load_scenario",
    "reference_scenario",
    "save_scenario",
]
