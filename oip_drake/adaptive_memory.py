"""Adaptive memory: a change detector on the filter's innovations decides the estimator's window.

A fixed memory T_m trades stability (a long window averages noise and uses more data) against
adaptability (a short window forgets an old goal quickly). Adaptive memory lets the window grow
while the goal holds and restarts it when the innovations say that the agent changed its mind:

* **The statistic.** Each update's normalised innovation nu = e' S^-1 e is chi-square with m
  degrees of freedom (m measured entries) when the filter's model and R are right. The detector
  works on its log level z = log(nu / m) relative to a baseline b, an exponential average of
  the past levels, so that a filter whose innovations are consistently larger than R
  predicts (model error, an unconverged estimate) is judged against its own level, not against
  R. A one-sided CUSUM accumulates the excess, divided by the run's own spread of the level
  when that is wider than chi-square's: g = max(0, g + (z - b) / s - drift).
* **The threshold.** A detection is declared when g exceeds a threshold h, by default calibrated
  for a stated false-alarm rate per update: the same detector is run on chi-square(m) draws, as
  a consistent filter would produce them under the configured R, and h is the smallest value
  whose alarm rate does not exceed the target (:func:`calibrated_threshold`).
* **The switch time.** The estimated switch time is the first step of the CUSUM's current
  excursion (the step after g was last 0), but not earlier than ``max_lookback`` steps before
  the detection, nor earlier than the current window start.
* **The window.** After a detection the window restarts at the estimated switch time: the
  window start is the latest restart (0 before any) but at least ``min_memory`` steps before the
  update, so that the prediction always has some steps of data, and at most ``max_memory``
  steps before it (None: no cap, OCIL's use of the data while the goal holds).

The estimator also inflates the goal block of its covariance at each detection, by a variance
matched to the detecting innovation (see :attr:`AdaptiveMemory.inflation_rule` and
:func:`matched_inflation`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from oip_drake.validation import is_count, is_real, positive_number

#: The seed and the number of chi-square draws of the threshold calibration (fixed, so that the
#: same settings always give the same threshold).
CALIBRATION_SEED = 20261216
CALIBRATION_STEPS = 50_000
#: What a detection inflates: the goal's position entries, or the whole goal block.
INFLATED_ENTRIES = ("goal-position", "goal")
#: How a detection sizes the inflation: matched to the detecting innovation, or always the cap.
INFLATION_RULES = ("matched", "fixed")


@dataclass(frozen=True)
class AdaptiveMemory:
    """Settings of the adaptive memory; checked when made (a ValueError names the field).

    Args:
        false_alarm_rate: the target probability of a detection per update when nothing
            changed and the filter is consistent (calibrates ``threshold``).
        threshold: the CUSUM threshold h; None: calibrated for ``false_alarm_rate``.
        drift: subtracted from each step's excess log level (in nats; a change that multiplies
            the normalised innovation by less than e^drift is never accumulated).
        baseline_rate: how fast the baseline follows the log level (the weight of the newest
            step in its exponential average, in (0, 1]).
        spread_rate: how fast the spread follows the squared excess log level, in (0, 1]: the
            spread, an exponential average updated only while no excursion is under way (g =
            0), is the run's own variability of the level; each step's excess is divided by
            sqrt(spread / v) when that exceeds 1, v the variance of log(chi-square(m) / m).
            Without noise the innovations' level varies far more than chi-square's, and this
            keeps that variability from accumulating into false alarms. None: no scaling.
        min_memory: the shortest window (steps); after a detection, no new one is declared
            at the next ``min_memory - 1`` updates.
        max_memory: the longest window (steps); None: no cap.
        max_lookback: the estimated switch time is at most this many steps before the detection.
        goal_variance: the largest variance a detection adds to the goal's position entries,
            in their units squared (m^2 for the quadrotor). At a detection the inflated
            entries' block of the covariance becomes the current block plus v D, with their
            correlations to the other entries removed: D is the same block of the prior
            covariance P0 divided by P0's largest variance among the goal's position entries
            (P0's shape; the identity when those variances are all zero), v is in [0,
            ``goal_variance``] (with ``inflation_rule="fixed"``, always ``goal_variance``). An
            absolute bound, so that the inflation does not depend on how wide P0 is: the
            default 1 m^2 is 1e4 times a P0 of 1e-4 (a filter without noise, whose goal then
            needs much more room) and a tenth of a P0 of 10 (a filter under noise, which a
            larger inflation lets jump).
        inflation_rule: "matched": v is the variance in [0, goal_variance] under which the
            detecting update's innovation is most likely (see :func:`matched_inflation`): an
            innovation that a new goal explains gets a large inflation, one that it does not
            (under noise, most false alarms) little, so a false alarm does not turn a wide prior
            into a jump of the goal; but a detecting innovation whose normalised value exceeds
            ``full_inflation_level`` x m gets the whole inflation, since the filter's covariance
            does not explain it and a likelihood match would rest on a wrong model. "fixed": v
            is always ``goal_variance``.
        full_inflation_level: see ``inflation_rule``.
        inflated_entries: "goal-position" (the goal's position entries: a new intention is a new
            place to go, while the target's velocity and attitude usually stay) or "goal" (the
            whole goal block).
        update_in_new_window: at a detection, make the update again in the restarted window
            with the inflated covariance (one more OCP solve), so that the estimate responds at
            once; False: keep the update made in the old window and restart from the next one.
    """

    false_alarm_rate: float = 0.005
    threshold: float | None = None
    drift: float = 0.25
    baseline_rate: float = 0.2
    spread_rate: float | None = 0.1
    min_memory: int = 2
    max_memory: int | None = None
    max_lookback: int = 10
    goal_variance: float = 1.0
    inflation_rule: str = "matched"
    full_inflation_level: float = 10.0
    inflated_entries: str = "goal-position"
    update_in_new_window: bool = True

    def __post_init__(self) -> None:
        rate = self.false_alarm_rate
        if not (is_real(rate) and 0 < rate < 1):
            raise ValueError(f"false_alarm_rate: expected a number in (0, 1), got {rate!r}")
        if self.threshold is not None:
            positive_number(self.threshold, "threshold")
        if not (is_real(self.drift) and math.isfinite(self.drift) and self.drift >= 0):
            raise ValueError(f"drift: expected a number >= 0, got {self.drift!r}")
        if not (is_real(self.baseline_rate) and 0 < self.baseline_rate <= 1):
            raise ValueError(f"baseline_rate: expected a number in (0, 1], got {self.baseline_rate!r}")
        if self.spread_rate is not None and not (is_real(self.spread_rate) and 0 < self.spread_rate <= 1):
            raise ValueError(f"spread_rate: expected None or a number in (0, 1], got {self.spread_rate!r}")
        for name in ("min_memory", "max_lookback"):
            if not is_count(getattr(self, name)):
                raise ValueError(f"{name}: expected an integer >= 1, got {getattr(self, name)!r}")
        if self.max_memory is not None and not (
            is_count(self.max_memory) and self.max_memory >= self.min_memory
        ):
            raise ValueError(
                f"max_memory: expected None or an integer >= min_memory ({self.min_memory}), "
                f"got {self.max_memory!r}"
            )
        if not (
            is_real(self.goal_variance) and math.isfinite(self.goal_variance) and self.goal_variance >= 0
        ):
            raise ValueError(f"goal_variance: expected a number >= 0, got {self.goal_variance!r}")
        if not isinstance(self.update_in_new_window, bool):
            raise ValueError(
                f"update_in_new_window: expected true or false, got {self.update_in_new_window!r}"
            )
        positive_number(self.full_inflation_level, "full_inflation_level")
        if self.inflation_rule not in INFLATION_RULES:
            raise ValueError(
                f"inflation_rule: expected one of {INFLATION_RULES}, got {self.inflation_rule!r}"
            )
        if self.inflated_entries not in INFLATED_ENTRIES:
            raise ValueError(
                f"inflated_entries: expected one of {INFLATED_ENTRIES}, got {self.inflated_entries!r}"
            )

    def resolved_threshold(self, degrees_of_freedom: int) -> float:
        """``threshold``, or the calibrated one for ``degrees_of_freedom`` measured entries."""
        if self.threshold is not None:
            return float(self.threshold)
        return calibrated_threshold(
            degrees_of_freedom, self.false_alarm_rate, self.drift, self.baseline_rate, self.spread_rate
        )

    def to_dict(self) -> dict:
        """The settings as plain numbers (the scenario files' ``memory`` object)."""
        return {name: getattr(self, name) for name in self.__dataclass_fields__}


@dataclass(frozen=True)
class DetectorState:
    """The detector's run-time state (part of the estimator's state).

    Args:
        statistic: the CUSUM statistic g after the last update.
        baseline: the running log level b (NaN before the first update).
        spread: the running squared excess of the level (NaN before the first update).
        excursion_start: the first step of the current excursion (g > 0 since then).
        restart: the step the window restarted at (0 before any detection).
        last_detection: the step of the last detection (-1: none).
        detections: ((step, statistic, switch step), ...) of every detection so far.
    """

    statistic: float = 0.0
    baseline: float = float("nan")
    spread: float = float("nan")
    excursion_start: int = 0
    restart: int = 0
    last_detection: int = -1
    detections: tuple[tuple[int, float, int], ...] = ()


def memory_json(memory: int | AdaptiveMemory | None) -> int | str | dict | None:
    """``memory`` as in a scenario file: T_m, None, "adaptive" (the default settings) or
    ``{"adaptive": {the settings that differ from the defaults}}``."""
    if not isinstance(memory, AdaptiveMemory):
        return memory
    defaults = AdaptiveMemory().to_dict()
    changed = {name: value for name, value in memory.to_dict().items() if value != defaults[name]}
    return {"adaptive": changed} if changed else "adaptive"


def window_start(settings: AdaptiveMemory, detector: DetectorState, step: int) -> int:
    """The window start of the update at ``step``: the ``detector``'s restart, at least
    ``min_memory`` and at most ``max_memory`` steps of ``settings`` back (never before 0)."""
    start = detector.restart
    if settings.max_memory is not None:
        start = max(start, step - settings.max_memory)
    return max(0, min(start, step - settings.min_memory))


def detect(
    settings: AdaptiveMemory,
    detector: DetectorState,
    step: int,
    normalised_innovation: float,
    degrees_of_freedom: int,
    threshold: float,
    current_start: int,
) -> tuple[DetectorState, bool]:
    """One detector step on the update at ``step``; returns the new state and whether a switch
    was detected.

    Args:
        settings: the adaptive memory's settings.
        detector: the detector's state before this update.
        step: the update's step.
        normalised_innovation: the update's e' S^-1 e; a non-finite or non-positive value leaves
            the state unchanged.
        degrees_of_freedom: the number of measured entries m.
        threshold: the CUSUM threshold (see :meth:`AdaptiveMemory.resolved_threshold`).
        current_start: the window start of this update (a restart never goes back beyond it).
    """
    if not (math.isfinite(normalised_innovation) and normalised_innovation > 0):
        return detector, False
    level = math.log(normalised_innovation / degrees_of_freedom)
    variance = level_variance(degrees_of_freedom)
    if not math.isfinite(detector.baseline):
        return replace(detector, baseline=level, spread=variance, excursion_start=step + 1), False
    statistic, baseline, spread = _cusum_step(
        detector.statistic, detector.baseline, detector.spread, level, settings, variance
    )
    excursion_start = step + 1 if statistic == 0.0 else detector.excursion_start
    armed = detector.last_detection < 0 or step - detector.last_detection >= settings.min_memory
    if not (armed and statistic > threshold):
        return replace(
            detector, statistic=statistic, baseline=baseline, spread=spread, excursion_start=excursion_start
        ), False
    switch = max(detector.excursion_start, step - settings.max_lookback, current_start)
    switch = min(switch, step)
    return (
        DetectorState(
            statistic=0.0,
            baseline=level,
            spread=spread,
            excursion_start=step + 1,
            restart=switch,
            last_detection=step,
            detections=(*detector.detections, (step, statistic, switch)),
        ),
        True,
    )


def matched_inflation(
    innovation: np.ndarray, base_covariance: np.ndarray, goal_covariance: np.ndarray, largest: float
) -> float:
    """The factor c in [0, ``largest``] under which the innovation e is most likely:
    e ~ N(0, S0 + c G) (a maximum-likelihood covariance match).

    ``base_covariance`` S0 is the innovation covariance with the inflated entries' correlations
    removed, ``goal_covariance`` G = C_g D C_g' the innovation covariance that one unit of the
    inflation adds (D: P0's block in its shape, see ``goal_variance``; c is then a variance).
    With S0 = L L' and L^-1 G L^-T = V diag(lambda) V', twice the negative log-likelihood is,
    up to a constant, sum_i log(1 + c lambda_i) + w_i^2 / (1 + c lambda_i) for w = V' L^-1 e:
    an innovation along the directions the goal moves gives a large c, one the goal cannot
    explain (noise, model error) a small one, however large it is. The maximum is found on a
    logarithmic grid (and c = 0; the grid reaches down to 0.01 / max lambda, so that a strongly
    observed goal's small optimum is not missed) and refined by golden-section search. A
    degenerate S0 gives ``largest``.
    """
    largest = float(largest)
    if largest <= 0:
        return 0.0
    try:
        factor = np.linalg.cholesky(base_covariance)
        whitened = np.linalg.solve(factor, innovation)
        half = np.linalg.solve(factor, goal_covariance)
        whitened_goal = np.linalg.solve(factor, half.T)
        eigenvalues, vectors = np.linalg.eigh(0.5 * (whitened_goal + whitened_goal.T))
    except np.linalg.LinAlgError:
        return largest
    weights = (vectors.T @ whitened) ** 2
    eigenvalues = np.maximum(eigenvalues, 0.0)
    if not (np.all(np.isfinite(weights)) and np.all(np.isfinite(eigenvalues))):
        return largest

    def cost(c: np.ndarray) -> np.ndarray:
        scale = 1.0 + np.multiply.outer(c, eigenvalues)
        return np.sum(np.log(scale) + weights / scale, axis=-1)

    grid = largest * np.logspace(-8.0, 0.0, 81)
    lowest = 1e-2 / eigenvalues.max() if eigenvalues.max() > 0 else grid[0]
    if lowest < grid[0]:
        decades = math.ceil(math.log10(grid[0] / lowest))
        grid = np.concatenate([grid[0] * np.logspace(-decades, 0.0, 10 * decades, endpoint=False), grid])
    grid = np.concatenate([[0.0], grid])
    values = cost(grid)
    best = int(np.argmin(values))
    if best == 0:
        return 0.0
    low, high = grid[best - 1], grid[min(best + 1, len(grid) - 1)]
    ratio = 0.5 * (math.sqrt(5.0) - 1.0)
    for _ in range(40):
        left, right = high - ratio * (high - low), low + ratio * (high - low)
        if cost(np.array([left]))[0] <= cost(np.array([right]))[0]:
            high = right
        else:
            low = left
    middle = 0.5 * (low + high)
    return float(middle if cost(np.array([middle]))[0] <= values[best] else grid[best])


def level_variance(degrees_of_freedom: int) -> float:
    """The variance of log(X / m) for X ~ chi-square(m), m = ``degrees_of_freedom``: the trigamma
    function at m / 2 (by its recurrence up to 6 and its asymptotic series there, to about 2e-10
    relative)."""
    x, total = 0.5 * degrees_of_freedom, 0.0
    while x < 6.0:
        total, x = total + 1.0 / x**2, x + 1.0
    return (
        total + 1 / x + 1 / (2 * x**2) + 1 / (6 * x**3) - 1 / (30 * x**5) + 1 / (42 * x**7) - 1 / (30 * x**9)
    )


def _cusum_step(
    statistic: float, baseline: float, spread: float, level: float, settings: AdaptiveMemory, variance: float
) -> tuple[float, float, float]:
    """(g, b, spread) after one log level: the CUSUM step against the old baseline (the excess
    scaled by the run's spread, see :attr:`AdaptiveMemory.spread_rate`), then the baseline moved
    towards the level (an exponential average: a jump in the level is accumulated before the
    baseline catches up, a slow drift is followed), and, outside an excursion, the spread."""
    excess = level - baseline
    scale = 1.0
    if settings.spread_rate is not None:
        scale = math.sqrt(max(1.0, spread / variance))
    statistic = max(0.0, statistic + excess / scale - settings.drift)
    if settings.spread_rate is not None and statistic == 0.0:
        spread = spread + settings.spread_rate * (excess * excess - spread)
    return statistic, baseline + settings.baseline_rate * excess, spread


@functools.lru_cache(maxsize=64)
def calibrated_threshold(
    degrees_of_freedom: int,
    false_alarm_rate: float,
    drift: float,
    baseline_rate: float,
    spread_rate: float | None = None,
) -> float:
    """The smallest CUSUM threshold whose alarm rate per update, on chi-square draws with
    ``degrees_of_freedom`` (a consistent filter), does not exceed ``false_alarm_rate``.

    The detector (baseline, spread and statistic, with a restart after each alarm) runs on
    :data:`CALIBRATION_STEPS` draws with a fixed seed; the threshold is found by bisection.
    """
    dof = int(degrees_of_freedom)
    if dof < 1:
        raise ValueError(f"degrees_of_freedom: expected an integer >= 1, got {degrees_of_freedom!r}")
    levels = np.log(np.random.default_rng(CALIBRATION_SEED).chisquare(dof, CALIBRATION_STEPS) / dof)
    settings = AdaptiveMemory(drift=drift, baseline_rate=baseline_rate, spread_rate=spread_rate)
    variance = level_variance(dof)

    def alarm_rate(threshold: float) -> float:
        alarms, statistic, baseline, spread = 0, 0.0, float(levels[0]), variance
        for level in levels[1:]:
            statistic, baseline, spread = _cusum_step(
                statistic, baseline, spread, float(level), settings, variance
            )
            if statistic > threshold:
                alarms, statistic, baseline = alarms + 1, 0.0, float(level)
        return alarms / (len(levels) - 1)

    low, high = 0.0, 1.0
    while alarm_rate(high) > false_alarm_rate:
        low, high = high, 2 * high
    for _ in range(20):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if alarm_rate(middle) > false_alarm_rate else (low, middle)
    return high
