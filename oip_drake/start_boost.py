"""Raising the start state's drift Q_xi for a while after the agent changes course.

With an estimated start state, Q_xi sets how far the window's start state may move away from
the last solution at each window shift. A large Q_xi lets the window follow an agent that
re-planned (a goal switch), but while the estimator is still settling on the first goal it lets
the start state soak up the innovations that should move the goal. This module detects a change
of course from the innovations themselves, so that Q_xi can stay small while the agent keeps its
goal and be large for a few steps after it turns.

The detector watches the change of the innovation from one update to the next, ||e_t - e_{t-1}||.
Model errors (a wrong mass, wrong weights) make the innovations large but smooth; a re-planning
agent changes its acceleration at once, so the change jumps. A jump of more than ``threshold``
times the median of the last ``history`` changes starts a boost: the window shifts of the next
``steps`` steps add ``scale`` times the start noise covariance instead of Q_xi.

Outside a boost the same history tells model error from observation noise. Noise makes the
innovations white: their changes are about sqrt(2) times their size (measured medians 1.2-1.4 at
normal noise 0.05). A model error makes them smooth: changes far below their size (medians 0.07-0.24
at noise 0). While the innovations are smooth, the settling on the goal is what the start state's
drift spoils, so Q_xi is multiplied by ``smooth_scale``; while they look like noise, Q_xi is the
settings', which the filter needs to follow the noisy start.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from oip_drake.validation import is_count, is_real, positive_number

#: The largest ``threshold`` and ``scale`` accepted.
MAX_FACTOR = 1e6


@dataclass(frozen=True)
class StartProcessBoost:
    """When and how much the estimator raises Q_xi (see the module).

    Args:
        threshold: a change of the innovation above this many times the median of the last
            ``history`` changes starts a boost.
        history: how many past changes the median takes; a detection needs at least half of
            them (rounded up).
        scale: during a boost each window shift adds ``scale`` times the start noise
            covariance (R unless ``start_noise_covariance`` is set) on the measured entries,
            in place of Q_xi; the estimator refuses a boost below Q_xi.
        steps: a boost covers the window shifts of this many steps after the detection.
        smooth_scale: outside a boost, while the innovations are smooth (see ``smooth_ratio``),
            the window shifts add this multiple of Q_xi (in [0, 1]); None: Q_xi always. Until
            half the history is there, the innovations count as smooth.
        smooth_ratio: the innovations count as smooth while the median of their last
            ``history`` changes is at most this multiple of the median of their sizes (white
            noise: about 1.4).
    """

    threshold: float = 5.0
    history: int = 10
    scale: float = 10.0
    steps: int = 20
    smooth_scale: float | None = 0.02
    smooth_ratio: float = 0.5

    def __post_init__(self) -> None:
        for name in ("threshold", "scale", "smooth_ratio"):
            value = positive_number(getattr(self, name), f"start_process_boost.{name}")
            if value > MAX_FACTOR:
                raise ValueError(
                    f"start_process_boost.{name}: expected at most {MAX_FACTOR:g}, got {value!r}"
                )
            object.__setattr__(self, name, value)  # a plain float (a numpy scalar is not JSON)
        if self.smooth_scale is not None:
            if not is_real(self.smooth_scale) or not 0 <= self.smooth_scale <= 1:
                raise ValueError(
                    "start_process_boost.smooth_scale: expected None or a number in [0, 1] (it lowers "
                    f"Q_xi), got {self.smooth_scale!r}"
                )
            object.__setattr__(self, "smooth_scale", float(self.smooth_scale))
        for name in ("history", "steps"):
            value = getattr(self, name)
            if not is_count(value) or (name == "history" and value < 2):
                least = 2 if name == "history" else 1
                raise ValueError(f"start_process_boost.{name}: expected an integer >= {least}, got {value!r}")
            object.__setattr__(self, name, int(value))

    def to_dict(self) -> dict:
        """The settings as plain numbers (a scenario file's ``filter.start_process_boost``)."""
        return {
            "threshold": self.threshold,
            "history": self.history,
            "scale": self.scale,
            "steps": self.steps,
            "smooth_scale": self.smooth_scale,
            "smooth_ratio": self.smooth_ratio,
        }


@dataclass(frozen=True)
class BoostState:
    """The detector's run-time state (part of the estimator's state).

    Args:
        previous: the innovation of the last update (measured entries), or None.
        changes: the last ``history`` changes ||e_t - e_{t-1}||.
        detection: the step of the last detection (-1: none).
        detections: the steps of every detection so far.
        sizes: the last ``history`` sizes ||e_t||.
    """

    previous: np.ndarray | None = None
    changes: tuple[float, ...] = ()
    detection: int = -1
    detections: tuple[int, ...] = ()
    sizes: tuple[float, ...] = ()


def boosted(boost: StartProcessBoost, state: BoostState, step: int) -> bool:
    """Whether the window shift made at ``step`` takes the boosted Q_xi: the shifts of the
    ``boost.steps`` steps after the last detection in ``state`` (not the detecting update's
    own); ``boost`` gives the steps."""
    return state.detection >= 0 and state.detection < step <= state.detection + boost.steps


def _judged(boost: StartProcessBoost, changes: tuple[float, ...]) -> bool:
    """Whether ``changes`` are enough to judge by (half of ``boost.history``, rounded up)."""
    return len(changes) >= (boost.history + 1) // 2


def smooth(boost: StartProcessBoost, state: BoostState) -> bool:
    """Whether the innovations in ``state`` are smooth by the settings ``boost`` (a model error,
    not noise; see the module), so that Q_xi takes ``boost.smooth_scale``: always False when it
    is None; True until half the history is there."""
    if boost.smooth_scale is None:
        return False
    if not _judged(boost, state.changes):
        return True
    return float(np.median(state.changes)) <= boost.smooth_ratio * float(np.median(state.sizes))


def observe_innovation(
    boost: StartProcessBoost, state: BoostState, step: int, innovation: np.ndarray
) -> tuple[BoostState, bool]:
    """The detector's state after ``state`` and the update at ``step`` with ``innovation``;
    and whether it detected a change of course there (by the settings ``boost``). A non-finite
    innovation is not observed."""
    innovation = np.asarray(innovation, dtype=float)
    if not np.all(np.isfinite(innovation)):
        return state, False
    sizes = (*state.sizes, float(np.linalg.norm(innovation)))[-boost.history :]
    if state.previous is None:
        return replace(state, previous=innovation.copy(), sizes=sizes), False
    change = float(np.linalg.norm(innovation - state.previous))
    history = state.changes[-boost.history :]
    detected = _judged(boost, history) and change > boost.threshold * float(np.median(history))
    changes = (*history, change)[-boost.history :]
    detection, detections = state.detection, state.detections
    if detected:
        detection, detections = step, (*detections, step)
    return BoostState(innovation.copy(), changes, detection, detections, sizes), detected
