"""Recordings: the CSV reader and its errors, cropping, resampling, timing report, rotations."""

import numpy as np
import pytest

from oip_drake.models import get_model
from oip_drake.models.quadrotor import quaternion_rate, rotation_matrix
from oip_drake.recordings import (
    body_rates,
    euler_from_quaternion,
    parse_recording,
    quaternion_from_euler,
    read_recording,
    write_recording,
)

HEADER = "time,x,y,z,roll,pitch,yaw"


def _rows(times):
    return "\n".join(f"{t},{t},{2 * t},1,0,0,{0.1 * t}" for t in times)


def _axis_rotation(angle, axis):
    """The right-handed rotation by ``angle`` about coordinate axis 0, 1 or 2."""
    c, s = np.cos(angle), np.sin(angle)
    return [
        np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    ][axis]


def test_euler_to_quaternion_matches_the_quadrotor_rotation_convention():
    rng = np.random.default_rng(0)
    angles = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(40, 3))
    quaternions = quaternion_from_euler(*angles.T)
    np.testing.assert_allclose(np.linalg.norm(quaternions, axis=1), 1.0)
    for q, (roll, pitch, yaw) in zip(quaternions, angles, strict=True):
        expected = _axis_rotation(yaw, 2) @ _axis_rotation(pitch, 1) @ _axis_rotation(roll, 0)
        np.testing.assert_allclose(rotation_matrix(q), expected, atol=1e-14)
    np.testing.assert_allclose(euler_from_quaternion(quaternions), angles, atol=1e-12)
    # A pure yaw is a rotation about the inertial z axis; body x then points along (cos, sin, 0).
    q = quaternion_from_euler(0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(q, [np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], atol=1e-15)


def test_body_rates_invert_the_model_quaternion_kinematics():
    w = np.array([0.3, -0.2, 0.5])
    dt = 1e-3
    quaternions = [quaternion_from_euler(0.1, 0.2, 0.3)]
    for _ in range(10):
        quaternions.append(quaternions[-1] + dt * quaternion_rate(quaternions[-1], w))
    np.testing.assert_allclose(body_rates(np.array(quaternions), dt)[5], w, rtol=1e-5)


def test_default_layout_with_and_without_header_and_column_map(tmp_path):
    times = np.array([0.0, 0.01, 0.02, 0.03])
    with_header = parse_recording(f"{HEADER}\n{_rows(times)}\n")
    without = parse_recording(_rows(times))
    np.testing.assert_array_equal(with_header.times, without.times)
    np.testing.assert_array_equal(with_header.positions[:, 1], 2 * times)
    np.testing.assert_array_equal(with_header.lines, [2, 3, 4, 5])
    assert with_header.channels == ("time", "x", "y", "z", "roll", "pitch", "yaw")
    # A spreadsheet's semicolon-separated export reads without a delimiter argument.
    semicolons = parse_recording(f"{HEADER}\n{_rows(times)}\n".replace(",", ";"))
    np.testing.assert_array_equal(semicolons.positions, with_header.positions)
    # Another layout: extra columns, different order, by header names or by column numbers.
    text = "frame;t;heading;px;py\n" + "\n".join(f"{i};{t};{0.5 * t};{t};{-t}" for i, t in enumerate(times))
    by_name = parse_recording(text, {"time": "t", "x": "px", "y": "py", "yaw": "heading"}, delimiter=";")
    by_number = parse_recording(text, {"time": 1, "x": 3, "y": 4, "yaw": 2}, delimiter=";")
    for recording in (by_name, by_number):
        np.testing.assert_array_equal(recording.positions[:, 1], -times)
        np.testing.assert_array_equal(recording.angles[:, 2], 0.5 * times)
        assert np.all(np.isnan(recording.positions[:, 2])) and recording.channels == ("time", "x", "y", "yaw")
    # The writer's format reads back exactly (to 9 significant digits).
    path = write_recording(tmp_path / "r.csv", times, np.ones((4, 3)), np.full((4, 3), 0.25))
    back = read_recording(path)
    np.testing.assert_array_equal(back.times, times)
    np.testing.assert_array_equal(back.angles, 0.25)


@pytest.mark.parametrize(
    "text, message",
    [
        ("", "empty recording: no data rows"),
        (f"{HEADER}\n", r"empty recording: a header \(line 1\) but no data rows"),
        (f"{HEADER}\n0,0,0,0,0,0,0\n0.01,0,0,0,0\n", r"line 3: missing columns: expected at least 7"),
        (
            "t,x,y\n0,0,0\n0.01,1,1\n",
            "header: missing columns time, z, roll, pitch, yaw; unknown column name 't'",
        ),
        (
            "time,x,y,z,roll,pitch,yw\n0,0,0,0,0,0,0\n0.01,1,1,0,0,0,0\n",
            "header: missing column yaw; unknown column name 'yw'",
        ),
        ("time,x,y,z,roll,pitch\n0,0,0,0,0,0\n0.01,1,1,0,0,0\n", r"header: missing column yaw \(the default"),
        (
            f"{HEADER}\n0,0,0,0,0,0,0\n0.02,0,0,0,0,0,0\n0.01,0,0,0,0,0,0\n",
            r"line 4: time stamps not increasing",
        ),
        (
            f"{HEADER}\n0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0\n0.01,1,0,0,0,0,0\n",
            r"line 4: duplicate time stamp 0.01",
        ),
        (
            f"{HEADER}\n0,0,0,0,0,0,0\n0.01,0,nan,0,0,0,0\n",
            r"line 3: NaN or infinite value in column 3 \(y\)",
        ),
        (f"{HEADER}\n0,0,0,0,0,0,0\n0.01,0,,0,0,0,0\n", r"line 3: column 3 \(y\): cannot read ''"),
        (f"# comment\n{HEADER}\n\n0,0,0,0,0,0,0\n", r"line 4: a recording needs at least 2 samples"),
    ],
)
def test_bad_recordings_name_the_problem_and_the_row(text, message):
    with pytest.raises(ValueError, match=message):
        parse_recording(text, source="bad.csv")


def test_bad_column_maps():
    with pytest.raises(ValueError, match="unknown channel 'speed'"):
        parse_recording(_rows([0, 0.01]), {"time": 0, "x": 1, "y": 2, "speed": 3})
    with pytest.raises(ValueError, match="missing columns: the map needs y"):
        parse_recording(_rows([0, 0.01]), {"time": 0, "x": 1})
    with pytest.raises(ValueError, match="no header column named 'px'"):
        parse_recording(f"{HEADER}\n{_rows([0, 0.01])}", {"time": "time", "x": "px", "y": "y"})
    with pytest.raises(ValueError, match="columns: x and time both read column 0"):
        parse_recording(_rows([0, 0.01]), {"time": 0, "x": 0, "y": 0})
    # Channel names match as header names do: case-insensitively, blanks ignored.
    upper = parse_recording(_rows([0, 0.01]), {"Time": 0, " X": 1, "y": 2})
    assert upper.channels == ("time", "x", "y")


def test_crop_window_relative_to_the_first_sample_and_outside_the_data():
    times = 5.0 + 0.01 * np.arange(301)
    recording = parse_recording(_rows(times), source="flight.csv")
    cropped = recording.crop(1.0, 2.0)
    assert cropped.times[0] == pytest.approx(6.0) and cropped.times[-1] == pytest.approx(7.0)
    assert cropped.lines[0] == 101
    with pytest.raises(
        ValueError,
        match=r"window: \[2, 4\] s is outside the data \(it ends after them\).*0 \.\. 3 s.*lines 1 \.\. 301",
    ):
        recording.crop(2.0, 4.0)
    with pytest.raises(ValueError, match=r"outside the data \(it starts before them\)"):
        recording.crop(-1.0, 1.0)
    with pytest.raises(ValueError, match="start < end"):
        recording.crop(2.0, 1.0)


def test_resample_nearest_and_linear_with_jitter():
    rng = np.random.default_rng(1)
    times = 0.01 * np.arange(201) + rng.uniform(-0.002, 0.002, 201)
    times[0] = 0.0
    text = "\n".join(f"{t},{3 * t},{-t},1,0,0,{0.2 * t}" for t in times)
    recording = parse_recording(text)
    timing = recording.timing(0.1)
    assert timing.samples == 201 and abs(timing.median_period - 0.01) < 1e-3
    assert 0 < timing.jitter_max < 0.0041 and timing.gaps == ()
    nearest = recording.resample(0.1)
    linear = recording.resample(0.1, "linear")
    assert nearest.steps == linear.steps == int(times[-1] / 0.1 + 1e-9) + 1
    # Nearest: off by at most the jitter plus half a sample period; linear: exact for a linear path.
    assert np.abs(nearest.positions[:, 0] - 3 * nearest.times).max() <= 3 * 0.0071
    np.testing.assert_allclose(linear.positions[:, 0], 3 * linear.times, atol=1e-12)
    np.testing.assert_allclose(linear.angles[:, 2], 0.2 * linear.times, atol=1e-12)


def test_gaps_longer_than_a_period_become_nan_steps_and_are_reported():
    times = np.concatenate([0.01 * np.arange(0, 41), 0.01 * np.arange(66, 121)])  # 0.40 .. 0.66 s missing
    recording = parse_recording(_rows(times), source="gappy.csv")
    timing = recording.timing(0.1)
    assert len(timing.gaps) == 1
    gap = timing.gaps[0]
    assert gap.start == pytest.approx(0.40) and gap.end == pytest.approx(0.66) and gap.line == 42
    assert "1 gap(s) longer than 0.1 s" in timing.summary()
    for interpolation in ("nearest", "linear"):
        sampled = recording.resample(0.1, interpolation)
        assert list(np.flatnonzero(sampled.missing)) == [5, 6]
        assert np.all(np.isnan(sampled.positions[[5, 6]])) and np.all(np.isfinite(sampled.positions[[4, 7]]))
        # Velocities and body rates: NaN in the gap only; beside it one-sided differences (the
        # central ones spread the gap's NaN to steps 4 and 7, whose updates were skipped).
        states = recording.resample(0.1, interpolation, velocities=True).states(
            get_model("quadrotor-hardware")
        )
        assert np.all(np.isnan(states[[5, 6], 3:])) and np.all(np.isfinite(states[[0, 4, 7, 12], 3:]))
        np.testing.assert_allclose(states[4, 3:6], (states[4, 0:3] - states[3, 0:3]) / 0.1, rtol=1e-12)
    # A gap shorter than the period is no gap at 0.1 s.
    assert recording.timing(0.5).gaps == ()


def test_states_of_each_model_and_unrecorded_measurements():
    times = 0.01 * np.arange(101)
    text = "\n".join(f"{t},{t},{2 * t},0.6,0.01,-0.02,{0.5 * t}" for t in times)
    sampled = parse_recording(text).resample(0.1, velocities=True)
    quadrotor = get_model("quadrotor-hardware")
    states = sampled.states(quadrotor)
    np.testing.assert_allclose(
        states[:, 0:3], np.column_stack([sampled.times, 2 * sampled.times, np.full(11, 0.6)])
    )
    np.testing.assert_allclose(states[:, 3:6], np.tile([1.0, 2.0, 0.0], (11, 1)), atol=1e-9)
    np.testing.assert_allclose(states[:, 6:10], quaternion_from_euler(0.01, -0.02, 0.5 * sampled.times))
    np.testing.assert_allclose(states[:, 12], 0.5 * np.cos(0.01) * np.cos(0.02), rtol=1e-3)  # body yaw rate
    robot = get_model("ground-robot")
    np.testing.assert_allclose(
        sampled.states(robot), np.column_stack([sampled.times, 2 * sampled.times, 0.5 * sampled.times])
    )
    planar = parse_recording("\n".join(f"{t},{t},{2 * t}" for t in times), {"time": 0, "x": 1, "y": 2})
    sampled = planar.resample(0.1)
    assert sampled.observations(robot, (0, 1)).shape == (11, 2)
    with pytest.raises(ValueError, match=r"measurement: state entry 2 \('psi'\) .* not in the recording"):
        sampled.observations(robot, (0, 1, 2))
    with pytest.raises(ValueError, match=r"'vx'.*finite differences"):
        parse_recording(text).resample(0.1).observations(quadrotor, range(13))


def test_yaw_is_unwrapped_and_quaternions_stay_continuous():
    times = 0.01 * np.arange(401)
    yaw = np.angle(np.exp(1j * 2.0 * times))  # wraps at pi
    text = "\n".join(f"{t},0,0,0,0,0,{a}" for t, a in zip(times, yaw, strict=True))
    sampled = parse_recording(text).resample(0.1, "linear")
    np.testing.assert_allclose(sampled.angles[:, 2], 2.0 * sampled.times, atol=1e-9)
    quaternions = sampled.quaternions()
    assert np.all(np.sum(quaternions[1:] * quaternions[:-1], axis=1) > 0.9)


def _jittered(rate, samples, jitter=0.002, seed=3):
    times = np.arange(samples) / rate + np.random.default_rng(seed).uniform(-jitter, jitter, samples)
    times[0] = 0.0
    return times


def test_jitter_of_a_log_at_the_estimator_period_is_no_gap():
    """A 10 Hz log with +-2 ms jitter at dt 0.1: about half its intervals exceed dt, none is a gap."""
    times = _jittered(10.0, 51)
    assert np.sum(np.diff(times) > 0.1) > 10
    recording = parse_recording(_rows(times), source="10hz.csv")
    timing = recording.timing(0.1)
    assert timing.gaps == () and timing.period == pytest.approx(1.5 * timing.median_period)
    assert timing.to_dict()["gap_threshold"] == timing.period and timing.warning is None
    for interpolation in ("nearest", "linear"):
        sampled = recording.resample(0.1, interpolation)
        assert not sampled.missing.any() and np.all(np.isfinite(sampled.positions))
        assert sampled.timing == timing
    # A missing sample (an interval of two periods) still is a gap.
    dropped = parse_recording(_rows(np.delete(times, 20)), source="10hz.csv")
    (gap,) = dropped.timing(0.1).gaps
    assert gap.start == pytest.approx(times[19]) and gap.end == pytest.approx(times[21]) and gap.line == 21
    # Every step strictly inside the gap is NaN, those within jitter of its ends too.
    assert list(np.flatnonzero(dropped.resample(0.1).missing)) == [19, 20, 21]


def test_a_log_slower_than_dt_warns_and_is_resampled_without_gaps():
    recording = parse_recording(_rows(_jittered(10.0, 31)), source="slow.csv")
    timing = recording.timing(0.05)
    assert timing.gaps == () and timing.dt == 0.05
    assert timing.warning.startswith("the median sample period 0.1001 s is longer than dt = 0.05 s")
    assert timing.summary().splitlines()[1].startswith("warning: the median sample period")
    assert timing.to_dict()["warning"] == timing.warning
    sampled = recording.resample(0.05, "linear")
    assert sampled.steps == 61 and not sampled.missing.any() and sampled.timing.warning == timing.warning
    assert recording.timing().warning is None and recording.timing(0.1).warning is None


def test_head_keeps_the_gaps_of_the_kept_steps():
    times = np.concatenate([0.01 * np.arange(0, 41), 0.01 * np.arange(66, 101), 0.01 * np.arange(130, 201)])
    sampled = parse_recording(_rows(times)).resample(0.1)
    assert [round(g.start, 2) for g in sampled.timing.gaps] == [0.4, 1.0]
    assert [round(g.start, 2) for g in sampled.head(8).timing.gaps] == [0.4]  # steps up to 0.7 s
    assert sampled.head(11).timing.gaps == sampled.timing.gaps[:1]  # the step at 1.0 s is a sample
    assert sampled.head(12).timing.gaps == sampled.timing.gaps
    assert sampled.head(3).timing.gaps == () and sampled.head(3).timing.samples == sampled.timing.samples


@pytest.mark.parametrize(
    "first, message",
    [
        (
            "0,0,0,0.6,0,0,x",
            r"line 1: column 7 \(yaw\): cannot read 'x' as a number \(the line is read as data",
        ),
        ("0,0,O,0.6,0,0,0", r"line 1: column 3 \(y\): cannot read 'O'"),
    ],
)
def test_a_first_row_with_a_typo_is_data_not_a_header(first, message):
    with pytest.raises(ValueError, match=message):
        parse_recording(f"{first}\n0.01,0,0,0.6,0,0,0\n0.02,0,0,0.6,0,0,0\n", source="typo.csv")


def test_header_rows_and_names_match_case_insensitively():
    rows = _rows([0, 0.01, 0.02])
    # A header is a row without numbers, or one holding every name the layout looks up.
    for header in (
        HEADER,
        "Time, X, Y, Z, Roll, Pitch, Yaw",
        "time,x,y,z,roll,pitch,yaw,1",
    ):
        recording = parse_recording(f"{header}\n{rows}")
        assert recording.times.size == 3 and recording.lines[0] == 2
    # A header of other names is not read by position: the default layout needs its names.
    with pytest.raises(ValueError, match="header: missing columns time, x, y, z, roll, pitch, yaw; unknown"):
        parse_recording(f"frame,t,u,v,w,a,b\n{rows}")
    text = "frame;T;Heading;PX;PY;2\n" + "\n".join(
        f"{i};{t};0;{t};{-t};0" for i, t in enumerate([0, 0.1, 0.2])
    )
    for names in (
        {"time": "t", "x": "px", "y": "py", "yaw": "HEADING"},
        {"time": " T", "x": "PX", "y": "Py"},
    ):
        recording = parse_recording(text, names, delimiter=";")
        np.testing.assert_array_equal(recording.positions[:, 1], [0, -0.1, -0.2])
    with pytest.raises(ValueError, match="line 1: column 2 \\(time\\): cannot read 'T'"):
        parse_recording(text, {"time": 1, "x": 3, "y": 4}, delimiter=";")  # numbers in row 1: data


def test_dt_accepts_numpy_numbers_and_rejects_bool():
    recording = parse_recording(_rows(0.01 * np.arange(21)))
    for dt in (np.float64(0.1), np.float32(0.1), 0.1):
        sampled = recording.resample(dt)
        assert sampled.steps == 3 and type(sampled.dt) is float
    for dt in (True, "0.1", -0.1, float("nan")):
        with pytest.raises(ValueError, match="dt: expected a positive number"):
            recording.resample(dt)


def test_channel_values_compute_the_quaternions_once(monkeypatch):
    from oip_drake import recordings

    sampled = parse_recording(_rows(0.01 * np.arange(21))).resample(0.1, velocities=True)
    calls = []
    original = recordings.quaternion_from_euler
    monkeypatch.setattr(recordings, "quaternion_from_euler", lambda *a: calls.append(1) or original(*a))
    assert {"qw", "wz"} <= set(sampled.channel_values()) and len(calls) == 1


@pytest.mark.parametrize("ending", ["\n", "\r\n", "\r"], ids=["lf", "crlf", "cr"])
def test_a_file_read_line_by_line_equals_its_text_parsed_whole(tmp_path, ending):
    """read_recording streams the file; its rows, line numbers and errors are those of the text."""
    lines = [
        "# exported",
        HEADER,
        "",
        "0,0,0,1,0,0,0",
        "# pause",
        "",
        "0.01,0.1,0.2,1,0,0,0.1",
        "0.02,0.2,0.4,1,0,0,0.2",
    ]
    text = ending.join(lines) + ending
    path = tmp_path / "flight.csv"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())  # with Excel's byte-order mark
    streamed, whole = read_recording(path), parse_recording(text)
    np.testing.assert_array_equal(streamed.lines, [4, 7, 8])
    np.testing.assert_array_equal(streamed.lines, whole.lines)
    for name in ("times", "positions", "angles"):
        np.testing.assert_array_equal(getattr(streamed, name), getattr(whole, name))
    path.write_bytes((text + "0.02,0.3,0.6,1,0,0,0.3" + ending).encode())
    with pytest.raises(
        ValueError, match=r"flight.csv: line 9: duplicate time stamp 0.02 s after 0.02 s \(line 8\)"
    ):
        read_recording(path)
