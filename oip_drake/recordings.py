"""Motion-capture recordings: read, check, crop, resample at the estimator's period, turn into states.

The default file layout is the common 7-column export, one row per sample::

    time, x, y, z, roll, pitch, yaw        # s, m, m, m, rad, rad, rad; the header row is optional

Without a column map, a header must hold these seven names (in any order and case; extra
columns are ignored): a missing name or an unknown one (a typo) is an error naming it.

Other layouts are read with a column map, e.g. ``{"time": 0, "x": 2, "y": 3, "yaw": 7}`` (0-based
column numbers) or ``{"time": "t", "x": "px", ...}`` (header names). Channels left out of the map
are not recorded (their state entries are NaN and cannot be measured).

Euler angles are roll about x, pitch about y, yaw about z, composed as R = Rz(yaw) Ry(pitch)
Rx(roll) (body to inertial, the usual motion-capture convention); they become the quadrotor
model's Hamilton quaternion [w, x, y, z] with ``rotation_matrix(q) == R``, kept continuous in
sign from one sample to the next.

Every error is a ``ValueError`` naming the problem and the 1-based file line of the row.
"""

from __future__ import annotations

import io
import itertools
import math
import numbers
import os
from array import array
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from oip_drake.model import ControlModel
from oip_drake.validation import parses_as_float

#: The channels a recording can hold, in the order of the default 7-column layout.
CHANNELS = ("time", "x", "y", "z", "roll", "pitch", "yaw")
REQUIRED_CHANNELS = ("time", "x", "y")
#: The state names a recording gives values for (SampledRecording.channel_values), each with the
#: channels it needs: positions, their velocities, Euler angles, and from the attitude the
#: quaternion and body rates.
_CHANNELS_NEEDED = {
    "x": {"x"}, "rx": {"x"}, "px": {"x"}, "y": {"y"}, "ry": {"y"}, "py": {"y"},
    "z": {"z"}, "rz": {"z"}, "roll": {"roll"}, "pitch": {"pitch"}, "yaw": {"yaw"}, "psi": {"yaw"},
    "vx": {"x"}, "vy": {"y"}, "vz": {"z"},
    **{name: {"roll", "pitch", "yaw"} for name in ("qw", "qx", "qy", "qz", "wx", "wy", "wz")},
}  # fmt: skip
INTERPOLATIONS = ("nearest", "linear")
#: Time stamps closer than this (s) are the same instant when resampling.
TIME_TOLERANCE = 1e-9
#: A gap is an interval between samples longer than this many median sample periods (and than dt).
GAP_PERIODS = 1.5
#: The timing report warns when the median sample period exceeds dt by more than this fraction.
SLOW_LOG_TOLERANCE = 0.01


def gap_threshold(median_period: float, dt: float | None = None) -> float:
    """The longest sample interval that is no gap: max(dt, 1.5 ``median_period``) (s).

    Timing jitter makes about half of the intervals of a log sampled at the estimator's period
    longer than dt; 1.5 median periods tells those from missing samples.
    """
    threshold = GAP_PERIODS * median_period
    return threshold if dt is None else max(float(dt), threshold)


# --- rotations --------------------------------------------------------------------------------


def quaternion_from_euler(roll, pitch, yaw) -> np.ndarray:
    """Hamilton quaternions [w, x, y, z] (..., 4) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll, pitch, yaw = (0.5 * np.asarray(a, dtype=float) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def euler_from_quaternion(q) -> np.ndarray:
    """(roll, pitch, yaw) (..., 3) of the quaternions ``q`` [w, x, y, z] (..., 4), normalised first."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q / np.linalg.norm(q, axis=-1, keepdims=True), -1, 0)
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def _continuous_sign(quaternions: np.ndarray) -> np.ndarray:
    """Flips signs so that the first quaternion has w >= 0 and neighbours have a positive dot."""
    out = quaternions.copy()
    previous = np.array([1.0, 0.0, 0.0, 0.0])
    for k, q in enumerate(out):
        if not np.all(np.isfinite(q)):
            continue
        if q @ previous < 0:
            out[k] = -q
        previous = out[k]
    return out


def finite_differences(values: np.ndarray, dt: float) -> np.ndarray:
    """d values / dt (K, d) by central differences of each column of ``values`` (K, d) sampled
    every ``dt`` s, one-sided at the ends of each run of finite values, so that a gap (NaN) leaves
    the samples beside it their own estimate; NaN in a gap and in a run of a single sample."""
    result = np.full(values.shape, np.nan)
    for column in range(values.shape[1]):
        finite = np.isfinite(values[:, column])
        edges = np.flatnonzero(np.diff(np.concatenate([[False], finite, [False]]).astype(int)))
        for start, stop in zip(edges[::2], edges[1::2], strict=True):
            if stop - start >= 2:
                result[start:stop, column] = np.gradient(values[start:stop, column], dt)
    return result


def body_rates(quaternions: np.ndarray, dt: float) -> np.ndarray:
    """Body angular rates w (K, 3) from q' = 1/2 q (x) [0, w], by central differences of the
    ``quaternions`` (K, 4) sampled every ``dt`` s (one-sided at the ends, and beside a gap:
    :func:`finite_differences`)."""
    q_dot = finite_differences(quaternions, dt)
    w, x, y, z = quaternions.T
    dw, dx, dy, dz = q_dot.T
    # 2 * vector part of conj(q) (x) q'.
    return 2 * np.stack(
        [
            w * dx - x * dw - y * dz + z * dy,
            w * dy + x * dz - y * dw - z * dx,
            w * dz - x * dy + y * dx - z * dw,
        ],
        axis=-1,
    )


# --- timing -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Gap:
    """An interval between consecutive samples longer than the gap threshold, see :func:`gap_threshold`.

    Args:
        start: the time of the sample before the gap (s after the first sample).
        end: the time of the sample after it (s after the first sample).
        line: the file line of the sample that ends the gap.
    """

    start: float
    end: float
    line: int  # file line of the sample that ends the gap

    @property
    def duration(self) -> float:
        """end - start (s)."""
        return self.end - self.start


@dataclass(frozen=True)
class TimingReport:
    """Sample-time statistics of a recording: nominal period, jitter, and gaps longer than ``period``
    (the gap threshold, max(dt, 1.5 median periods), see :func:`gap_threshold`).

    Args:
        samples: the number of samples.
        duration: the time from the first to the last sample (s).
        median_period: the median sample interval (s).
        jitter_std: the standard deviation of the sample intervals (s).
        jitter_max: the largest |interval - median interval| (s).
        period: the gap threshold (s).
        gaps: the gaps, in order.
        dt: the resampling period (s), if any.
    """

    samples: int
    duration: float
    median_period: float
    jitter_std: float  # standard deviation of the sample periods (s)
    jitter_max: float  # largest |period - median period| (s)
    period: float  # the gap threshold: a gap is a sample interval longer than this (s)
    gaps: tuple[Gap, ...] = ()
    dt: float | None = None  # the resampling period, if any (s)

    @property
    def warning(self) -> str | None:
        """Set when the recording is sampled more slowly than the estimator runs (the median
        period more than 1 % longer than dt; timing jitter moves a log's median by less)."""
        if self.dt is None or self.median_period <= (1 + SLOW_LOG_TOLERANCE) * self.dt:
            return None
        return (
            f"the median sample period {self.median_period:.4g} s is longer than dt = {self.dt:g} s: "
            "several estimator steps share a sample (nearest) or interpolate between samples (linear)"
        )

    def to_dict(self) -> dict:
        """Plain JSON (the ``timing`` entry of a replay's results.json)."""
        return {
            "samples": self.samples,
            "duration": self.duration,
            "median_period": self.median_period,
            "rate_hz": 1.0 / self.median_period if self.median_period > 0 else None,
            "jitter_std": self.jitter_std,
            "jitter_max": self.jitter_max,
            "dt": self.dt,
            "gap_threshold": self.period,
            "gaps": [
                {"start": g.start, "end": g.end, "duration": g.duration, "line": g.line} for g in self.gaps
            ],
            "warning": self.warning,
        }

    def summary(self) -> str:
        """One line (two with a warning): samples, duration, rate, jitter and gaps."""
        rate = 1.0 / self.median_period if self.median_period > 0 else float("nan")
        text = (
            f"{self.samples} samples over {self.duration:.3f} s, {rate:.1f} Hz, "
            f"jitter {1e3 * self.jitter_std:.2f} ms std / {1e3 * self.jitter_max:.2f} ms max"
        )
        if self.gaps:
            text += f"; {len(self.gaps)} gap(s) longer than {self.period:g} s: " + ", ".join(
                f"{g.start:.3f}-{g.end:.3f} s (line {g.line})" for g in self.gaps
            )
        if self.warning:
            text += f"\nwarning: {self.warning}"
        return text

    def until(self, time: float) -> TimingReport:
        """The report with only the gaps that start before ``time`` (s after the first sample)."""
        return replace(self, gaps=tuple(g for g in self.gaps if g.start < time - TIME_TOLERANCE))


# --- recordings -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Recording:
    """Raw samples of a recording: time stamps (s, as in the file), positions and Euler angles.

    ``positions`` (K, 3) and ``angles`` (K, 3, roll pitch yaw) hold NaN in the columns of channels
    that were not recorded (``channels`` lists those that were); ``lines`` the file line of each row.

    Args:
        times: time stamps (K,), s, increasing.
        positions: x, y, z (K, 3), m.
        angles: roll, pitch, yaw (K, 3), rad.
        lines: the 1-based file line of each sample (K,).
        channels: the channels the file had.
        source: names the recording in messages (the file path).
    """

    times: np.ndarray
    positions: np.ndarray
    angles: np.ndarray
    lines: np.ndarray
    channels: tuple[str, ...] = CHANNELS
    source: str = "recording"

    @property
    def duration(self) -> float:
        """The time from the first to the last sample (s)."""
        return float(self.times[-1] - self.times[0])

    @property
    def relative_times(self) -> np.ndarray:
        """Time stamps relative to the first sample."""
        return self.times - self.times[0]

    def crop(self, start: float = 0.0, end: float | None = None) -> Recording:
        """The samples in [start, end] s after the first sample (end None: to the last sample)."""
        duration = self.duration
        end = duration if end is None else end
        span = (
            f"the recording spans 0 .. {duration:.6g} s after its first sample "
            f"(lines {self.lines[0]} .. {self.lines[-1]} of {self.source})"
        )
        if not (math.isfinite(start) and math.isfinite(end)) or start >= end:
            raise ValueError(f"window: expected start < end, got [{start:g}, {end:g}] s")
        if start < -TIME_TOLERANCE or end > duration + TIME_TOLERANCE:
            where = "starts before" if start < -TIME_TOLERANCE else "ends after"
            raise ValueError(f"window: [{start:g}, {end:g}] s is outside the data (it {where} them): {span}")
        relative = self.relative_times
        keep = (relative >= start - TIME_TOLERANCE) & (relative <= end + TIME_TOLERANCE)
        if keep.sum() < 2:
            raise ValueError(f"window: [{start:g}, {end:g}] s holds fewer than 2 samples: {span}")
        return Recording(
            self.times[keep],
            self.positions[keep],
            self.angles[keep],
            self.lines[keep],
            self.channels,
            self.source,
        )

    def timing(self, dt: float | None = None) -> TimingReport:
        """Jitter and gaps; a gap is an interval longer than max(dt, 1.5 median periods) (1.5
        median periods without ``dt``), the same rule as :meth:`resample`'s."""
        periods = np.diff(self.times)
        median = float(np.median(periods))
        threshold = gap_threshold(median, dt)
        relative = self.relative_times
        gaps = tuple(
            Gap(float(relative[i]), float(relative[i + 1]), int(self.lines[i + 1]))
            for i in np.flatnonzero(periods > threshold + TIME_TOLERANCE)
        )
        return TimingReport(
            samples=int(self.times.size),
            duration=self.duration,
            median_period=median,
            jitter_std=float(np.std(periods)),
            jitter_max=float(np.max(np.abs(periods - median))),
            period=threshold,
            gaps=gaps,
            dt=None if dt is None else float(dt),
        )

    def resample(
        self, dt: float, interpolation: str = "nearest", velocities: bool = False
    ) -> SampledRecording:
        """Samples at t_k = t_0 + k dt (t_0 the first sample) up to the last sample (within half a
        recorded period), by the nearest sample or linear interpolation.

        A step that falls inside a gap (between two samples more than max(dt, 1.5 median sample
        periods) apart, see :func:`gap_threshold`) is NaN, so the estimator skips its update.
        ``velocities`` adds finite-difference linear velocities and body rates.
        """
        if not (isinstance(dt, numbers.Real) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: expected a positive number, got {dt!r}")
        if interpolation not in INTERPOLATIONS:
            raise ValueError(f"interpolation: expected one of {INTERPOLATIONS}, got {interpolation!r}")
        dt = float(dt)
        relative = self.relative_times
        median = float(np.median(np.diff(relative)))
        # The last step may lie up to half a recorded period after the last sample (timing jitter).
        end = relative[-1] + 0.5 * median
        steps = math.floor(end / dt + 1e-9) + 1
        times = dt * np.arange(steps)
        after = np.clip(np.searchsorted(relative, times - TIME_TOLERANCE), 1, relative.size - 1)
        before = after - 1
        t0, t1 = relative[before], relative[after]
        exact_before = np.abs(times - t0) <= TIME_TOLERANCE
        exact_after = np.abs(times - t1) <= TIME_TOLERANCE
        in_gap = (t1 - t0 > gap_threshold(median, dt) + TIME_TOLERANCE) & ~exact_before & ~exact_after
        angles = _unwrap(self.angles)
        if interpolation == "nearest":
            index = np.where(times - t0 <= t1 - times, before, after)
            positions, angles = self.positions[index], angles[index]
        else:
            weight = np.clip((times - t0) / (t1 - t0), 0.0, 1.0)[:, None]
            positions = (1 - weight) * self.positions[before] + weight * self.positions[after]
            angles = (1 - weight) * angles[before] + weight * angles[after]
        positions = positions.copy()
        angles = angles.copy()
        positions[in_gap] = np.nan
        angles[in_gap] = np.nan
        return SampledRecording(
            dt=dt,
            times=times,
            positions=positions,
            angles=angles,
            missing=in_gap,
            channels=self.channels,
            interpolation=interpolation,
            velocities=bool(velocities),
            timing=self.timing(dt),
            start_time=float(self.times[0]),
            source=self.source,
            recorded_times=relative,
            recorded_positions=self.positions,
        )


def _unwrap(angles: np.ndarray) -> np.ndarray:
    """Angles unwrapped along time (columns that are not recorded stay NaN)."""
    out = angles.copy()
    for column in range(angles.shape[1]):
        finite = np.isfinite(angles[:, column])
        if finite.any():
            out[finite, column] = np.unwrap(angles[finite, column])
    return out


@dataclass(frozen=True)
class SampledRecording:
    """A recording resampled at the estimator's period: step k is at ``times[k]`` = k dt.

    ``angles`` are unwrapped along time (yaw may leave (-pi, pi]); ``missing`` marks steps inside
    a gap (all channels NaN there).

    Args:
        dt: the period (s).
        times: step times (K,), s after the window's first sample.
        positions: x, y, z per step (K, 3), m.
        angles: unwrapped roll, pitch, yaw per step (K, 3), rad.
        missing: True for the steps inside a gap (K,).
        channels: the recorded channels.
        interpolation: "nearest" or "linear".
        velocities: whether velocities and body rates were added by finite differences.
        timing: the sample-time report of the resampled window.
        start_time: the window's first sample time (s after the recording's first sample).
        source: names the recording in messages.
        recorded_times: the raw sample times of the window (s), for plots.
        recorded_positions: the raw positions of the window, for plots.
    """

    dt: float
    times: np.ndarray
    positions: np.ndarray
    angles: np.ndarray
    missing: np.ndarray
    channels: tuple[str, ...]
    interpolation: str
    velocities: bool
    timing: TimingReport
    start_time: float = 0.0
    source: str = "recording"
    recorded_times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    recorded_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    @property
    def steps(self) -> int:
        """K, the number of steps."""
        return int(self.times.size)

    def head(self, steps: int) -> SampledRecording:
        """The first ``steps`` steps (e.g. to stop at the estimator's horizon); ``timing`` keeps
        the gaps that start before the last of them."""
        times = self.times[:steps]
        return replace(
            self,
            times=times,
            positions=self.positions[:steps],
            angles=self.angles[:steps],
            missing=self.missing[:steps],
            timing=self.timing.until(float(times[-1])) if times.size else replace(self.timing, gaps=()),
        )

    def quaternions(self) -> np.ndarray:
        """(K, 4) Hamilton quaternions [w, x, y, z] of the Euler angles, continuous in sign."""
        return _continuous_sign(quaternion_from_euler(*self.angles.T))

    def channel_values(self) -> dict[str, np.ndarray]:
        """State entries the recording provides, keyed by the state names models use."""
        x, y, z = self.positions.T
        roll, pitch, yaw = self.angles.T
        values = {"x": x, "y": y, "z": z, "rx": x, "ry": y, "rz": z, "px": x, "py": y}
        values.update(roll=roll, pitch=pitch, yaw=yaw, psi=yaw)
        quaternions = self.quaternions()
        values.update(zip(("qw", "qx", "qy", "qz"), quaternions.T, strict=True))
        if self.velocities:
            velocity = finite_differences(self.positions, self.dt)
            values.update(zip(("vx", "vy", "vz"), velocity.T, strict=True))
            values.update(zip(("wx", "wy", "wz"), body_rates(quaternions, self.dt).T, strict=True))
        recorded = set(self.channels)
        return {name: value for name, value in values.items() if _CHANNELS_NEEDED[name] <= recorded}

    @staticmethod
    def _state_channels(model: ControlModel) -> list[str]:
        """The recording's name for each state entry of ``model``: its state name, except that the
        model's position entries whose names are not x, y, z (e.g. a Drake system's x0, x1, x2)
        read the x, y, z channels in order."""
        names = list(model.state_names)
        positions = list(model.position_state_indices)
        if not {names[i] for i in positions} & {"x", "y", "z"}:
            for channel, i in zip(("x", "y", "z"), positions, strict=False):
                names[i] = channel
        return names

    def states(self, model: ControlModel) -> np.ndarray:
        """(K, n) states of ``model`` (NaN where the recording has no value for a state entry)."""
        values = self.channel_values()
        states = np.full((self.steps, model.state_size), np.nan)
        for i, name in enumerate(self._state_channels(model)):
            if name in values:
                states[:, i] = values[name]
        return states

    def observations(self, model: ControlModel, indices: Sequence[int]) -> np.ndarray:
        """(K, len(indices)): the entries ``indices`` of :meth:`states` for ``model``; every one
        must be recorded (ValueError otherwise)."""
        values = self.channel_values()
        channels = self._state_channels(model)
        for i in indices:
            name = channels[i]
            if name not in values:
                hint = ""
                if name[0] in "vw" and not self.velocities:
                    hint = " (estimate them by finite differences: --velocities, resample(velocities=True))"
                elif name not in _CHANNELS_NEEDED:
                    hint = (
                        " (a replay reads state entries by name: x, y, z, roll, pitch, yaw, qw-qz, "
                        "vx-vz, wx-wz, and the model's position entries as x, y, z)"
                    )
                raise ValueError(
                    f"measurement: state entry {i} ({model.state_names[i]!r}) of model {model.name!r} is not "
                    f"in the recording{hint}; measure fewer entries"
                )
        return self.states(model)[:, list(indices)]


# --- reading and writing ----------------------------------------------------------------------


def read_recording(
    path: str | os.PathLike,
    columns: Mapping[str, int | str] | None = None,
    delimiter: str | None = None,
) -> Recording:
    """Reads a motion-capture log (default layout :data:`CHANNELS`, header optional).

    The file is read line by line into the channels' numbers, so a long log needs about as
    much memory as its size, not many times that.

    Args:
        path: the CSV file.
        columns: channel name -> 0-based column number or header name, for other layouts; None
            for the default layout (by header names where there is a header).
        delimiter: the column separator; None means a semicolon when the line has one, else a
            comma when it has one, else whitespace (numbers with decimal points). Lines starting
            with ``#`` are comments.

    Returns:
        The :class:`Recording`. Raises ValueError naming the file, the line and the column.
    """
    path = Path(path)
    try:
        # Excel's "CSV UTF-8" starts with a byte-order mark, which utf-8-sig drops.
        with path.open(encoding="utf-8-sig", newline="") as lines:
            return _parse_lines(lines, columns, delimiter, str(path))
    except (OSError, UnicodeDecodeError) as error:
        raise ValueError(f"{path}: cannot read the recording: {error}") from None


def parse_recording(
    text: str,
    columns: Mapping[str, int | str] | None = None,
    delimiter: str | None = None,
    source: str = "recording",
) -> Recording:
    """The :class:`Recording` in ``text``; ``columns`` and ``delimiter`` are those of
    :func:`read_recording`, and ``source`` names the text in error messages."""
    return _parse_lines(io.StringIO(text, newline=None), columns, delimiter, source)


def _parse_lines(
    lines: Iterable[str], columns: Mapping[str, int | str] | None, delimiter: str | None, source: str
) -> Recording:
    """Parses the rows of ``lines`` as they come: only the numbers of the mapped channels are kept."""
    rows = ((number, line.strip()) for number, line in enumerate(_text_lines(lines), start=1))
    rows = ((number, line) for number, line in rows if line and not line.startswith("#"))
    first = next(rows, None)
    if first is None:
        raise ValueError(f"{source}: empty recording: no data rows")
    first_number, first_items = first[0], _split(first[1], delimiter)
    header = None
    if _is_header(first_items, columns):
        header_line, header = first_number, first_items
        first = next(rows, None)
        if first is None:
            raise ValueError(f"{source}: empty recording: a header (line {header_line}) but no data rows")
        first_number, first_items = first[0], _split(first[1], delimiter)
    column_of = _column_map(columns, header, source)
    needed = max(column_of.values()) + 1
    names = sorted(column_of, key=column_of.get)
    targets = [(channel, column, CHANNELS.index(channel)) for channel, column in column_of.items()]
    first_is_data = header is None and not all(parses_as_float(item) for item in first_items)
    values = array("d")  # len(CHANNELS) numbers per row, NaN where a channel is not mapped
    numbers_of_lines = array("q")
    row = [math.nan] * len(CHANNELS)
    for r, (number, items) in enumerate(
        itertools.chain([(first_number, first_items)], ((n, _split(line, delimiter)) for n, line in rows))
    ):
        if len(items) < needed:
            raise ValueError(
                f"{source}: line {number}: missing columns: expected at least {needed} "
                f"({', '.join(names)}), got {len(items)}"
            )
        for channel, column, index in targets:
            item = items[column]
            try:
                value = float(item)
            except ValueError:
                hint = (
                    " (the line is read as data, not as a header, since some of its items are numbers)"
                    if r == 0 and first_is_data
                    else ""
                )
                raise ValueError(
                    f"{source}: line {number}: column {column + 1} ({channel}): "
                    f"cannot read {item!r} as a number{hint}"
                ) from None
            if not math.isfinite(value):
                raise ValueError(
                    f"{source}: line {number}: NaN or infinite value in column {column + 1} ({channel})"
                )
            row[index] = value
        values.extend(row)
        numbers_of_lines.append(number)
    data = np.frombuffer(values, dtype=float).reshape(-1, len(CHANNELS)).copy()
    del values
    lines_of_rows = np.frombuffer(numbers_of_lines, dtype=np.int64).astype(int)
    times = data[:, 0]
    periods = np.diff(times)
    for i in np.flatnonzero(periods <= 0):
        kind = "duplicate time stamp" if periods[i] == 0 else "time stamps not increasing:"
        raise ValueError(
            f"{source}: line {lines_of_rows[i + 1]}: {kind} {times[i + 1]:.9g} s "
            f"after {times[i]:.9g} s (line {lines_of_rows[i]})"
        )
    if times.size < 2:
        raise ValueError(f"{source}: line {lines_of_rows[0]}: a recording needs at least 2 samples, got 1")
    return Recording(
        times=times,
        positions=data[:, 1:4],
        angles=data[:, 4:7],
        lines=lines_of_rows,
        channels=tuple(channel for channel in CHANNELS if channel in column_of),
        source=source,
    )


def _text_lines(lines: Iterable[str]) -> Iterator[str]:
    """The lines of ``lines`` split as ``str.splitlines`` splits them (a file read with
    ``newline=""`` keeps a lone carriage return, the line end of old Mac exports, inside a line)."""
    for chunk in lines:
        yield from chunk.splitlines() or [""]  # a blank line is a line: the numbers stay the file's


def _split(line: str, delimiter: str | None) -> list[str]:
    if delimiter is None:  # a semicolon (spreadsheets in many locales), a comma, else whitespace
        delimiter = ";" if ";" in line else "," if "," in line else None
    return [item.strip() for item in line.split(delimiter)]


def _header_name(name: str) -> str:
    """Header names match case-insensitively, ignoring surrounding blanks."""
    return name.strip().lower()


def _is_header(items: list[str], columns: Mapping[str, int | str] | None) -> bool:
    """Whether the first row is a header: none of its items is a number, or it holds every name
    the layout looks up (the channel names by default, else the column map's header names).

    Any other row with an item that is no number is a data row with a typo (reported as such).
    """
    if not any(parses_as_float(item) for item in items):
        return True
    names = {_header_name(item) for item in items}
    if columns is None:
        wanted = set(CHANNELS)
    else:
        wanted = {_header_name(column) for column in columns.values() if isinstance(column, str)}
    return bool(wanted) and wanted <= names


def _column_map(
    columns: Mapping[str, int | str] | None, header: list[str] | None, source: str
) -> dict[str, int]:
    """Channel -> 0-based column; by header names where the header has them, else by position."""
    lowered = [_header_name(name) for name in header] if header else []
    if columns is None:
        if header is None:
            return {channel: i for i, channel in enumerate(CHANNELS)}
        missing = [channel for channel in CHANNELS if channel not in lowered]
        if not missing:
            return {channel: lowered.index(channel) for channel in CHANNELS}
        unknown = [name.strip() for name in header if _header_name(name) not in CHANNELS]
        message = f"{source}: header: missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)}"
        if unknown:
            message += f"; unknown column name{'s' if len(unknown) > 1 else ''} " + ", ".join(
                repr(name) for name in unknown
            )
        raise ValueError(
            f"{message} (the default layout is {','.join(CHANNELS)}; give a column map for other layouts)"
        )
    result = {}
    for given, column in columns.items():
        channel = given.strip().lower() if isinstance(given, str) else given
        if channel not in CHANNELS:
            raise ValueError(f"columns: unknown channel {channel!r} (known: {', '.join(CHANNELS)})")
        if isinstance(column, str):
            if header is None or _header_name(column) not in lowered:
                raise ValueError(
                    f"{source}: missing columns: no header column named {column!r} (for {channel})"
                )
            column = lowered.index(_header_name(column))
        if isinstance(column, bool) or not isinstance(column, (int, np.integer)) or column < 0:
            raise ValueError(
                f"columns: {channel}: expected a column number >= 0 or a header name, got {column!r}"
            )
        if channel in result:
            raise ValueError(f"columns: channel {channel!r} is given more than once")
        shared = [other for other, index in result.items() if index == int(column)]
        if shared:
            raise ValueError(f"columns: {channel} and {shared[0]} both read column {int(column)}")
        result[channel] = int(column)
    missing = [channel for channel in REQUIRED_CHANNELS if channel not in result]
    if missing:
        raise ValueError(f"columns: missing columns: the map needs {', '.join(missing)}")
    return result


def write_recording(path: str | os.PathLike, times, positions, angles, header: bool = True) -> Path:
    """Writes the default 7-column layout (time, x, y, z, roll, pitch, yaw), one row per sample.

    Args:
        path: the CSV file to write.
        times: time stamps (K,), s.
        positions: x, y, z (K, 3), m.
        angles: roll, pitch, yaw (K, 3), rad.
        header: whether to write the header row.

    Returns:
        ``path`` as a Path.
    """
    times = np.asarray(times, dtype=float).reshape(-1)
    positions = np.asarray(positions, dtype=float)
    angles = np.asarray(angles, dtype=float)
    if positions.shape != (times.size, 3) or angles.shape != (times.size, 3):
        raise ValueError(
            f"positions and angles: expected shape ({times.size}, 3), "
            f"got {positions.shape} and {angles.shape}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rows = np.column_stack([times, positions, angles])
    lines = [",".join(CHANNELS)] if header else []
    lines += [",".join(f"{value:.9g}" for value in row) for row in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
