"""Additive observation noise, reproducible from a seed kept in the Context."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from oip_drake.systems.lifetime import weak_method
from oip_drake.validation import check_seed, is_count, positive_number

NOISE_KINDS = ("normal", "uniform")


def noise_sample(kind: str, level: float, seed: int, step: int, size: int) -> np.ndarray:
    """The noise (``size`` entries) added at sample ``step``: a pure function of (seed, step).

    ``kind`` normal: N(0, level^2) per entry; uniform: U(-level, level) per entry.
    """
    if level == 0.0:
        return np.zeros(size)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(step)]))
    if kind == "normal":
        return level * rng.standard_normal(size)
    return rng.uniform(-level, level, size)


class ObservationNoise(LeafSystem):
    """Adds noise to a state, sampled once per period: observation = state + v[k].

    Seeding: pydrake's ``RandomSource`` has no seed setter in Python, so the sample of period k is
    drawn from numpy's generator seeded with (seed, k). The seed is a numeric
    parameter of the Context (``set_seed``), so each context (e.g. each Monte-Carlo trial) has its
    own stream, and a sample does not depend on how often or in what order outputs are evaluated.

    Args:
        size: the number of entries of the state (the observation has the same size).
        dt: the sample period (s).
        kind: "normal" or "uniform".
        level: the standard deviation (normal) or the half-width (uniform).
        seed: the default seed, an integer in [0, 2**52).
        first_step: the first noisy sample; the samples before it are the state itself.

    .. pydrake_system::

        name: ObservationNoise
        input_ports:
        - state
        output_ports:
        - observation
    """

    def __init__(
        self,
        size: int,
        dt: float,
        kind: str = "normal",
        level: float = 0.0,
        seed: int = 0,
        first_step: int = 0,
    ):
        LeafSystem.__init__(self)
        if not is_count(size):
            raise ValueError(f"size: expected an integer >= 1, got {size!r}")
        dt = positive_number(dt, "dt")
        if kind not in NOISE_KINDS:
            raise ValueError(f"kind: expected one of {NOISE_KINDS}, got {kind!r}")
        level = positive_number(level, "level", allow_zero=True)
        check_seed(seed)
        if not (
            isinstance(first_step, (int, np.integer)) and not isinstance(first_step, bool) and first_step >= 0
        ):
            raise ValueError(f"first_step: expected an integer >= 0, got {first_step!r}")
        self.first_step = int(first_step)
        self.size = int(size)
        self.dt = float(dt)
        self.kind = kind
        self.level = float(level)
        self._seed_index = self.DeclareNumericParameter(BasicVector([float(seed)]))
        self.DeclareVectorInputPort("state", self.size)
        self.DeclareVectorOutputPort("observation", self.size, weak_method(self._calc_observation))

    def sample_index(self, time: float) -> int:
        """The sample k whose period holds ``time`` (s)."""
        return math.floor(time / self.dt + 1e-6)

    def get_seed(self, context) -> int:
        """The seed of ``context``."""
        return int(context.get_numeric_parameter(self._seed_index).GetAtIndex(0))

    def set_seed(self, context, seed: int) -> None:
        """Sets the ``seed`` of ``context`` (an integer in [0, 2**52))."""
        check_seed(seed)
        context.get_mutable_numeric_parameter(self._seed_index).SetAtIndex(0, float(seed))

    def _calc_observation(self, context, output):
        state = self.GetInputPort("state").Eval(context)
        step = self.sample_index(context.get_time())
        if step < self.first_step:
            output.SetFromVector(state)
            return
        noise = noise_sample(self.kind, self.level, self.get_seed(context), step, self.size)
        output.SetFromVector(state + noise)
