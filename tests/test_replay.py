"""Replay of recordings made by our own simulator, partial measurements in scenarios, the CLI."""

import json
import re

import numpy as np
import pytest

from oip_drake import cli, diagrams
from oip_drake.agent import simulate_agent
from oip_drake.diagrams import build_intention_prediction_diagram, simulate
from oip_drake.models import get_model
from oip_drake.models.quadrotor_hardware import QuadrotorHardware
from oip_drake.recordings import euler_from_quaternion, read_recording, write_recording
from oip_drake.replay import (
    DEFAULT_MEMORY,
    DEFAULT_P0,
    DEFAULT_P0_GOAL_POSITION,
    DEFAULT_R,
    ReplaySettings,
    replay,
    snapshot_steps,
)
from oip_drake.scenarios import Scenario, ScenarioError, reference_scenario

DT = 0.1
STEPS = 100
RATE = 100.0
JITTER = 0.002  # s, uniform
NOISE = 0.005  # m and rad, normal
QUADROTOR_GOAL = (2.5, 1.5, 0.6)
ROBOT_GOAL = (1.0, -4.0)
SECOND_GOAL = (0.5, 3.0, 1.0)  # where the quadrotor re-plans to in the goal-switch recording


def make_recording(path, name, goal, seed=0, gap=None, rate=RATE, noise=NOISE, switch=None):
    """The agent's optimal run to ``goal`` at dt = 0.1, sampled at ``rate`` (100 Hz) with timing
    jitter and ``noise`` (m and rad), written in the 7-column format; ``gap`` (t0, t1) drops the
    samples in between; ``switch`` (step, goal): the agent re-plans to a new goal there."""
    model = get_model(name)
    schedule = [(0, goal)] if switch is None else [(0, goal), switch]
    states, _ = simulate_agent(model, DT, STEPS, model.default_theta(), schedule)
    step_times = DT * np.arange(STEPS + 1)
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, STEPS * DT + 1e-9, 1 / rate) + rng.uniform(
        -JITTER, JITTER, round(STEPS * DT * rate) + 1
    )
    times[0] = 0.0
    if name == "ground-robot":
        zeros = np.zeros(STEPS + 1)
        positions = np.column_stack([states[:, 0], states[:, 1], zeros])
        angles = np.column_stack([zeros, zeros, states[:, 2]])
    else:
        positions = states[:, 0:3]
        angles = np.unwrap(euler_from_quaternion(states[:, 6:10]), axis=0)

    def sampled(columns):
        values = np.column_stack([np.interp(times, step_times, column) for column in columns.T])
        return values + noise * rng.normal(size=values.shape)

    positions, angles = sampled(positions), sampled(angles)
    keep = np.ones(times.size, dtype=bool) if gap is None else ~((times > gap[0]) & (times < gap[1]))
    return write_recording(path, times[keep], positions[keep], angles[keep])


@pytest.mark.parametrize(
    ("name", "goal"), [("quadrotor-hardware", QUADROTOR_GOAL), ("ground-robot", ROBOT_GOAL)]
)
def test_simulated_recording_replays_to_the_known_goal_measuring_planar_position(tmp_path, name, goal):
    path = make_recording(tmp_path / "run.csv", name, goal)
    recording = read_recording(path)
    timing = recording.timing(DT)
    assert timing.gaps == () and 0.001 < timing.jitter_std < 0.003
    results = replay(recording, name, ReplaySettings(measurement="xy", true_goal=goal))
    # The default horizon puts the final time at the last of the 101 resampled steps (t = 10 s,
    # where the agent arrives); the model's default_horizon plays no part.
    assert results.measurement == (0, 1) and results.steps == results.horizon == STEPS
    assert results.recorded_steps == STEPS + 1
    assert set(results.status[1:]) == {"updated"}
    distance = results.goal_distance()
    print(f"{name}: goal distance at k = 19, 49, 79, 99: {np.round(distance[[19, 49, 79, 99]], 4)}")
    assert distance[-1] < 0.1
    assert results.planar_goal_distance()[-1] < 0.1


def test_a_goal_walk_follows_a_goal_switch_in_a_recording(tmp_path, capsys):
    """An agent that re-plans at k = 50 from QUADROTOR_GOAL to SECOND_GOAL, measured by position:
    without a goal walk the estimate ends 0.30 m from the second goal, with Q_goal_position 1e-3
    (--Q-goal) 0.049 m (seeds 0-3: 0.30-0.35 against 0.049-0.134 m); the setting is recorded and
    a bad one is named by its option, before the recording is replayed."""
    path = make_recording(
        tmp_path / "switch.csv", "quadrotor-hardware", QUADROTOR_GOAL, switch=(50, SECOND_GOAL)
    )
    recording = read_recording(path)
    without = replay(
        recording, "quadrotor-hardware", ReplaySettings(measurement="position", true_goal=SECOND_GOAL)
    )
    out = tmp_path / "walk"
    args = ["replay", str(path), "--model", "quadrotor-hardware", "--measure", "position", "--no-plots"]
    true_goal = ",".join(map(str, SECOND_GOAL))
    assert cli.main([*args, "--true-goal", true_goal, "--Q-goal", "1e-3", "--out", str(out)]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["filter"]["Q_goal_position"] == 1e-3
    walk, plain_final = data["final"]["goal_distance"], without.goal_distance()[-1]
    print(f"final distance to the second goal: {plain_final:.3f} m without, {walk:.3f} m with")
    assert walk < 0.5 * plain_final
    capsys.readouterr()
    for bad, message in (("-1", "expected a number >= 0, got -1"), ("1e7", "expected a magnitude <= 1e+06")):
        assert cli.main([*args, f"--Q-goal={bad}", "--out", str(tmp_path / "bad")]) == 2
        assert f"--Q-goal: {message}" in capsys.readouterr().err
    assert not (tmp_path / "bad" / "results.json").exists()
    with pytest.raises(ValueError, match=r"^Q_goal_position: expected a number >= 0, got None"):
        replay(recording, "quadrotor-hardware", ReplaySettings(Q_goal_position=None))
    numpy_settings = ReplaySettings(measurement="position", Q_goal_position=np.float32(0.5), horizon=3)
    written = replay(recording, "quadrotor-hardware", numpy_settings).to_json_dict()["filter"]
    assert written["Q_goal_position"] == 0.5 and type(written["Q_goal_position"]) is float


def test_replay_with_the_observed_start_state_through_the_cli(tmp_path):
    """--start-state observed reaches the replay's estimator: a 5 mm x, y log of the ground robot
    ends closer to its goal than with the default estimated start state (measured: 0.0057
    against 0.037 m), and results.json records the start state and the relative floor; with
    --no-plots, a figure an earlier replay left in the folder is removed."""
    path = make_recording(tmp_path / "walk.csv", "ground-robot", ROBOT_GOAL)
    finals = {}
    for start_state in ("estimated", "observed"):
        out = tmp_path / start_state
        out.mkdir()
        (out / "replay_top_view.png").write_bytes(b"an earlier replay's figure")
        arguments = ["replay", str(path), "--model", "ground-robot", "--true-goal", "1,-4", "--out", str(out),
                     "--start-state", start_state, "--no-plots"]  # fmt: skip
        assert cli.main(arguments) == 0
        data = json.loads((out / "results.json").read_text())
        assert data["start_state"] == start_state and data["filter"]["relative_floor"] == 0.03
        finals[start_state] = data["final"]["goal_distance"]
        assert not (out / "replay_top_view.png").exists()  # --no-plots: it showed other results
    assert finals["observed"] < 0.5 * finals["estimated"] < 0.05


def test_start_hypotheses_run_in_a_replay_of_a_very_noisy_attitude_and_the_cli_turns_them_off(tmp_path):
    """Every entry measured with R = 0.25 (noise 0.5): the quadrotor's half-turned start
    attitudes run from the first update; --start-hypothesis-steps 0 turns them off."""
    path = make_recording(tmp_path / "flight.csv", "quadrotor-hardware", QUADROTOR_GOAL)
    counts = {}
    for steps in (10, 0):
        out = tmp_path / f"steps-{steps}"
        arguments = ["replay", str(path), "--model", "quadrotor-hardware", "--measure", "full",
                     "--velocities", "--R", "0.25", "--horizon", "14", "--out", str(out), "--no-plots",
                     "--start-hypothesis-steps", str(steps)]  # fmt: skip
        assert cli.main(arguments) == 0
        data = json.loads((out / "results.json").read_text())
        assert data["filter"]["start_hypothesis_steps"] == steps
        counts[steps] = data["start_hypotheses"]
    assert counts[10][:2] == [1, 4] and set(counts[0]) == {1}


def test_gap_steps_are_skipped_and_reported(tmp_path):
    path = make_recording(tmp_path / "gappy.csv", "ground-robot", ROBOT_GOAL, gap=(3.02, 3.38))
    results = replay(path, "ground-robot", ReplaySettings(true_goal=ROBOT_GOAL))
    (gap,) = results.sampled.timing.gaps
    lines = path.read_text().splitlines()
    assert float(lines[gap.line - 2].split(",")[0]) <= 3.02 < 3.38 <= float(lines[gap.line - 1].split(",")[0])
    skipped = [k for k, status in enumerate(results.status) if status == "skipped-non-finite-observation"]
    assert skipped == [31, 32, 33]
    data = results.to_json_dict()
    assert [item["step"] for item in data["skipped_steps"]] == [31, 32, 33]
    assert data["observation"][32] == [None, None]
    assert results.goal_distance()[-1] < 0.1


def test_replay_command_runs_headless_end_to_end(tmp_path, capsys):
    path = make_recording(tmp_path / "walk.csv", "ground-robot", ROBOT_GOAL)
    out = tmp_path / "out"
    # The window ends before the agent arrives (at 10 s, T = 100): the horizon is given.
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--true-goal", "1,-4", "--out", str(out),
                     "--window", "0", "8", "--measure", "xy", "--interpolation", "linear",
                     "--horizon", "100"]) == 0  # fmt: skip
    data = json.loads((out / "results.json").read_text())
    assert data["model"] == "ground-robot" and data["measurement_names"] == ["x", "y"]
    steps = len(data["goal_estimate"])
    assert steps in (80, 81) and data["true_goal"] == [1.0, -4.0]  # t = 8 s or the sample just before it
    assert data["timing"]["samples"] in (800, 801) and data["final"]["goal_distance"] < 0.1
    assert sorted(map(int, data["predicted_trajectories"])) == list(snapshot_steps(steps))
    for figure in ("replay_top_view.png", "replay_predictions.png", "replay_distance.png"):
        assert (out / figure).stat().st_size > 1000
    # Without a true goal: the distance to the last recorded position.
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--out", str(out), "--no-plots"]) == 0
    data = json.loads((out / "results.json").read_text())
    assert data["true_goal"] is None and data["goal_distance"] is None
    last = np.array(data["last_recorded_position"])
    final = np.array(data["final"]["goal_position_estimate"])
    assert data["final"]["distance_to_last_position"] == pytest.approx(np.linalg.norm(final - last))
    # Errors are one line naming the problem, exit status 2.
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--window", "5", "20"]) == 2
    assert "window: [5, 20] s is outside the data" in capsys.readouterr().err
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--measure", "full", "--no-plots",
                     "--out", str(out)]) == 0  # fmt: skip
    assert cli.main(["replay", str(path), "--model", "quadrotor-hardware", "--measure", "full"]) == 2
    assert "'vx'" in capsys.readouterr().err


SHORT = reference_scenario("r2").with_overrides(
    name="short", horizon=30, goal_schedule=[(0, (2.0, 10.0, 1.0)), (15, (10.0, 5.0, 1.0))], memory=10
)


def test_identity_selection_in_the_diagram_equals_the_full_state_filter():
    identity = SHORT.with_overrides(measurement=list(range(13)))
    handles = build_intention_prediction_diagram(identity)
    assert handles.diagram.HasSubsystemNamed("measurement")
    full, selected = simulate(SHORT), simulate(identity)
    np.testing.assert_allclose(selected.theta, full.theta, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(selected.status, full.status)


def test_position_measurement_in_the_simulation_diagram():
    scenario = SHORT.with_overrides(horizon=12, goal_schedule=[(0, (2.0, 10.0, 1.0))], measurement="position")
    handles = build_intention_prediction_diagram(scenario)
    assert handles.estimator.GetInputPort("observation").size() == 3 and handles.noise.size == 3
    assert scenario.filter_settings().measurement_covariance.shape == (3, 3)
    results = simulate(scenario)
    assert np.all(np.isnan(results.observation[:, 3:])) and np.all(np.isfinite(results.observation[:, :3]))
    np.testing.assert_allclose(results.observation[:, :3], results.true_state[:, :3])
    assert results.status[0] == "initial" and "updated" in results.status[1:]


def test_scenario_measurement_field_round_trip_and_errors():
    scenario = SHORT.with_overrides(measurement="xy", filter={"R": [1e-6, 2e-6]})
    assert scenario.measurement_indices() == (0, 1)
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    assert "measurement" not in SHORT.to_dict()
    listed = SHORT.with_overrides(measurement=[0, 1, 2])
    assert listed.measurement == (0, 1, 2) and Scenario.from_dict(listed.to_dict()) == listed
    with pytest.raises(ScenarioError, match=r"^measurement: expected one of 'full', 'position', 'xy'"):
        SHORT.with_overrides(measurement="velocity")
    with pytest.raises(ScenarioError, match=r"^measurement: state index 13 is outside 0\.\.12"):
        SHORT.with_overrides(measurement=[0, 13])
    with pytest.raises(
        ScenarioError, match=r"^filter.R: expected a number or 2 numbers \(the measurement's size\)"
    ):
        SHORT.with_overrides(measurement="xy", filter={"R": [1e-6] * 13})


@pytest.mark.parametrize(
    ("name", "goal"), [("quadrotor-hardware", (2.0, 1.0, 0.6)), ("ground-robot", (1.0, -4.0))]
)
def test_scenarios_with_the_hardware_models(name, goal):
    scenario = Scenario(name=name, model=name, dt=0.1, horizon=40, memory=30, goal_schedule=[(0, goal)],
                        measurement="xy", filter={"P0_goal_position": 0.01, "R": 1e-4})  # fmt: skip
    results = simulate(scenario)
    assert results.goal_estimate.shape == (40, len(goal))
    assert np.isfinite(results.goal_position_error[-1])
    # Measured: quadrotor-hardware 5.0 -> 0.070, ground-robot 16.5 -> 0.0066 (m^2).
    assert results.goal_position_error[-1] < 0.05 * results.goal_position_error[1]


def test_r2_measured_by_position_only_converges_on_each_goal():
    """Measured: err3 105 -> 42.0, 84.2 -> 2.27, 27.3 -> 1e-4 over the three goal segments
    (full state: 105 -> 25.2, 80.1 -> 3.79, 34.8 -> 7e-4); velocities of the start state come
    from finite differences of the measured positions, attitude and rates from the prediction. With
    the estimated start state position-only R2 settles later (err3 at k = 19 about 100)."""
    results = simulate(
        reference_scenario("r2").with_overrides(measurement="position", start_state="observed")
    )
    err3 = results.goal_position_error
    for first, last in ((1, 19), (20, 59), (60, 99)):
        assert err3[last] < 0.5 * err3[first], (first, last, err3[first], err3[last])
    assert err3[99] < 0.05**2, err3[99]
    assert all(status == "updated" for status in results.status[1:])


def test_a_10_hz_log_replays_without_gaps_and_the_cli_reports_its_timing(tmp_path, capsys):
    path = make_recording(tmp_path / "slow.csv", "ground-robot", ROBOT_GOAL, rate=10.0)
    out = tmp_path / "out"
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--window", "0", "4", "--out", str(out),
                     "--no-plots"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    assert data["timing"]["gaps"] == [] and data["skipped_steps"] == [] and data["timing"]["warning"] is None
    assert data["timing"]["gap_threshold"] == pytest.approx(1.5 * data["timing"]["median_period"])
    assert "gap" not in err and "warning" not in err and "replayed 40 of" not in err
    # Replayed at dt 0.05 the log is slower than the estimator: a warning line, no failure.
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--window", "0", "3", "--dt", "0.05",
                     "--out", str(out), "--no-plots"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    assert "\nwarning: the median sample period " in err and "longer than dt = 0.05 s" in err
    assert json.loads((out / "results.json").read_text())["skipped_steps"] == []


def test_planar_recording_on_the_quadrotor_reports_the_planar_distance_to_the_last_position(tmp_path, capsys):
    full = read_recording(make_recording(tmp_path / "run.csv", "quadrotor-hardware", QUADROTOR_GOAL))
    planar = tmp_path / "planar.csv"
    rows = [f"{t:.9g},{x:.9g},{y:.9g}" for t, (x, y, _) in zip(full.times, full.positions, strict=True)]
    planar.write_text("time,x,y\n" + "\n".join(rows) + "\n")
    out = tmp_path / "out"
    assert cli.main(["replay", str(planar), "--model", "quadrotor-hardware", "--columns", "time=0,x=1,y=2",
                     "--window", "0", "3", "--out", str(out), "--no-plots"]) == 0  # fmt: skip
    err = capsys.readouterr().err
    data = json.loads((out / "results.json").read_text())
    last = data["last_recorded_position"]
    assert last[2] is None and last[:2] == data["recorded_state"][-1][:2]
    nearest = np.argmin(np.abs(full.times - data["times"][-1]))  # the sample of the last step
    assert last[:2] == pytest.approx(full.positions[nearest, :2], abs=1e-9)
    final = np.array(data["final"]["goal_position_estimate"])
    distance = data["final"]["distance_to_last_position"]
    assert distance == pytest.approx(np.linalg.norm(final[:2] - last[:2]))
    assert f"{distance:.4g} m from the last recorded position" in err
    assert cli._number(None) == "n/a" and cli._number(0.123456) == "0.1235"


def test_horizon_default_validation_and_cut(tmp_path, capsys):
    path = make_recording(tmp_path / "walk.csv", "ground-robot", ROBOT_GOAL)
    # Default: the final time at the end of the window (6 s: T = 60), not the model's 100 steps.
    results = replay(path, "ground-robot", ReplaySettings(window=(0.0, 6.0)))
    assert results.horizon == results.steps == 60 and results.recorded_steps == 61
    assert not results.cut_by_horizon and results.to_json_dict()["recorded_steps"] == 61
    for horizon in (0, 1, -5, 2.5, True, "50"):
        with pytest.raises(ValueError, match=r"^horizon: expected an integer >= 2"):
            replay(path, "ground-robot", ReplaySettings(horizon=horizon))
    out = tmp_path / "out"
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--horizon", "0"]) == 2
    assert "error: --horizon: expected an integer >= 2 (steps), got 0" in capsys.readouterr().err
    # A horizon shorter than the data replays that many steps and says so.
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--window", "0", "6", "--horizon", "30",
                     "--out", str(out), "--no-plots"]) == 0  # fmt: skip
    assert "replayed 30 of 60 steps: the horizon T = 30 (3 s) ends before the data (6 s)" in (
        capsys.readouterr().err
    )
    data = json.loads((out / "results.json").read_text())
    assert data["horizon"] == 30 and len(data["status"]) == 30 and data["recorded_steps"] == 61
    # A longer horizon than the data: the agent arrives after it; every step is replayed.
    longer = replay(path, "ground-robot", ReplaySettings(window=(0.0, 2.0), horizon=50))
    assert longer.steps == 21 and longer.horizon == 50 and not longer.cut_by_horizon


def test_a_long_log_or_one_in_milliseconds_needs_an_explicit_horizon(tmp_path, capsys):
    """The default horizon is the whole log, and the run time grows with its square: a log in
    ms (10 s read as 10000 s) or of an hour ran silently for hours; now refused at once, naming
    the options, and an explicit horizon replays a part with a progress line."""
    path = make_recording(tmp_path / "walk.csv", "ground-robot", ROBOT_GOAL)
    recording = read_recording(path)
    in_ms = tmp_path / "walk_ms.csv"
    write_recording(in_ms, 1000.0 * recording.times, recording.positions, recording.angles)
    # A model without a horizon limit (the point mass reads x, y too): the generic length check.
    assert cli.main(["replay", str(in_ms), "--model", "point-mass", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert re.search(r"error: recording: 1000\d\d steps at dt = 0.1 s \(1000\d s\)", err)
    assert "--window" in err and "--horizon" in err and "in seconds?" in err
    assert not (tmp_path / "o" / "results.json").exists()
    with pytest.raises(ValueError, match=r"ReplaySettings.window, --window\).*ReplaySettings.horizon"):
        replay(in_ms, "point-mass")  # from Python the message names the settings as well
    # The ground robot's 60 s limit comes first, and asks about the time stamps as well.
    assert cli.main(["replay", str(in_ms), "--model", "ground-robot", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert re.search(
        r"error: recording: a horizon of 1000\d\d steps at dt = 0.1 s \(1000\d s\) is longer", err
    )
    assert "the 60 s over which ground-robot's OCP" in err and "in seconds?" in err
    assert cli.main(["replay", str(path), "--model", "quadrotr", "--out", str(tmp_path / "o")]) == 2
    assert "error: --model: unknown model 'quadrotr'" in capsys.readouterr().err
    # An explicit horizon replays the start of a longer log, reporting each step.
    ticks = []
    results = replay(in_ms, "ground-robot", ReplaySettings(window=(0.0, 3000.0), horizon=40),
                     progress=lambda done, total: ticks.append((done, total)))  # fmt: skip
    assert results.steps == 40 and ticks == [(k, 40) for k in range(1, 41)]


def test_a_byte_order_mark_and_a_drake_systems_position_names_are_read(tmp_path):
    """Excel's "CSV UTF-8" starts with a byte-order mark (refused as column '\ufefftime'); a
    model adapted from a Drake system names its states x0, x1, ...: its position entries read
    the x, y, z channels."""
    path = make_recording(tmp_path / "run.csv", "quadrotor-hardware", QUADROTOR_GOAL)
    marked = tmp_path / "marked.csv"
    for with_header in (True, False):
        text = path.read_text()
        if not with_header:
            text = text.split("\n", 1)[1]
        marked.write_bytes(b"\xef\xbb\xbf" + text.encode())
        np.testing.assert_array_equal(read_recording(marked).positions, read_recording(path).positions)
    model = get_model("drake-quadrotor")
    assert model.state_names[:3] == ("x0", "x1", "x2")
    sampled = read_recording(path).resample(DT)
    observations = sampled.observations(model, (0, 1, 2))
    np.testing.assert_array_equal(observations, sampled.positions)
    with pytest.raises(ValueError, match=r"state entry 6 \('x6'\).*by name"):
        sampled.observations(model, (0, 6))


def test_bad_true_goal_fails_before_the_replay(tmp_path):
    missing = tmp_path / "not-there.csv"  # the goal is checked before the file is read
    cases = [((1.0, 2.0, 3.0, 4.0), "expected 2 numbers, got 4"), ((1.0, np.nan), "expected finite")]
    for goal, message in [*cases, (("a", "b"), "expected numbers")]:
        with pytest.raises(ValueError, match=f"^true_goal: {message}"):
            replay(missing, "ground-robot", ReplaySettings(true_goal=goal))
    # dt within the model's range, as in a scenario file
    with pytest.raises(
        ValueError, match=r"^dt: expected a number in \[0.001, 1\] s for model 'ground-robot', got 3"
    ):
        replay(missing, "ground-robot", ReplaySettings(dt=3.0))
    for dt in ("0.1", float("nan")):
        with pytest.raises(ValueError, match=r"^dt: expected a number in"):
            replay(missing, "ground-robot", ReplaySettings(dt=dt))


def test_cli_columns_duplicates_and_the_memory_default(tmp_path, capsys):
    path = make_recording(tmp_path / "walk.csv", "ground-robot", ROBOT_GOAL)
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--columns", "time=0,x=1,y=2,x=3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--columns: channel 'x' is given more than once" in err
    out = tmp_path / "out"
    assert cli.main(["replay", str(path), "--model", "ground-robot", "--window", "0", "2", "--out", str(out),
                     "--no-plots"]) == 0  # fmt: skip
    assert json.loads((out / "results.json").read_text())["memory"] == DEFAULT_MEMORY
    replay_parser = cli._parser()._subparsers._group_actions[0].choices["replay"]
    text = " ".join(replay_parser.format_help().split())
    assert f"(default: {DEFAULT_MEMORY})" in text
    defaults = {
        "--P0 P0": DEFAULT_P0, "--P0-goal P0_GOAL": DEFAULT_P0_GOAL_POSITION, "--R R": DEFAULT_R,
        "--Q-goal Q_GOAL": ReplaySettings().Q_goal_position,
    }  # fmt: skip
    for option, default in defaults.items():
        shown = re.search(rf"{option} [^(]*\(default: ([^)]+)\)", text).group(1)
        assert float(shown) == default, (option, shown)


def test_replay_shares_plain_and_the_hardware_quadrotor_checks_its_constant():
    from oip_drake import plain_json
    from oip_drake import replay as replay_module
    from oip_drake.experiments import runner

    assert replay_module.plain is diagrams.plain is runner.plain is plain_json.plain
    model = QuadrotorHardware()
    assert "nominal_input" not in QuadrotorHardware.__dict__  # the quadrotor's, with g = 9.81
    np.testing.assert_allclose(model.nominal_input(model.default_theta()), 1.1 * 9.81 / 4)
    assert QuadrotorHardware(np.float64(0.03)).torque_coefficient == 0.03
    for bad in (0.0, -0.02, float("nan"), float("inf"), True, "0.02", None):
        with pytest.raises(ValueError, match=r"^torque_coefficient: expected a positive number"):
            QuadrotorHardware(bad)


def test_quadrotor_hardware_refuses_a_horizon_beyond_the_one_its_cost_is_bounded_over(tmp_path):
    """quadrotor-hardware's repulsion term makes its cost unbounded below beyond 15 s: a replay of
    a 30 s log ran over 15 min with every update failing. Such a horizon is refused at once,
    by the field that set it; 15 s itself is accepted (dt 0.1: 150 steps)."""
    times = np.arange(0.0, 16.0 + 1e-9, 0.01)
    positions = np.column_stack([0.1 * times, 0.05 * times, np.full(times.size, 0.6)])
    path = write_recording(tmp_path / "long.csv", times, positions, np.zeros((times.size, 3)))
    refused = (
        r"^recording: a horizon of 160 steps at dt = 0.1 s \(16 s\) is longer than the 15 s over which "
        r"quadrotor-hardware's OCP has a solution.*at most 150 steps"
    )
    with pytest.raises(ValueError, match=refused):
        replay(path, "quadrotor-hardware")
    with pytest.raises(ValueError, match=r"^horizon: a horizon of 151 steps"):
        replay(path, "quadrotor-hardware", ReplaySettings(window=(0.0, 2.0), horizon=151))
    # A log too long for the default horizon as well: the model's limit is named first (the
    # generic advice, a horizon of up to 500 steps, would be refused next).
    minute = np.arange(0.0, 60.0 + 1e-9, 0.01)
    flat = np.column_stack([0.01 * minute, 0.0 * minute, np.full(minute.size, 0.6)])
    long_path = write_recording(tmp_path / "minute.csv", minute, flat, np.zeros((minute.size, 3)))
    with pytest.raises(ValueError, match=r"^recording: a horizon of 600 steps .* at most 150 steps"):
        replay(long_path, "quadrotor-hardware")
    short = replay(path, "quadrotor-hardware", ReplaySettings(window=(0.0, 2.0), horizon=150))
    assert short.horizon == 150 and short.steps == 21 and set(short.status[1:]) == {"updated"}


def test_a_noisier_quadrotor_log_replays_to_its_goal_with_the_models_attitude_prior(tmp_path):
    """With x, y measured only, the estimated start state's unmeasured attitude and body rates
    had the generic prior variance 1: on a log with 30 mm noise (R its variance) they absorbed
    the innovations and the goal estimate ended 8.7 m away (0.10-8.7 m over four seeds). The
    quadrotors' own prior (0.01) ends within 0.03 m; the generic one is still a setting away."""
    path = make_recording(tmp_path / "noisy.csv", "quadrotor-hardware", QUADROTOR_GOAL, noise=0.03)
    settings = ReplaySettings(measurement="xy", true_goal=QUADROTOR_GOAL, R=0.03**2)
    results = replay(read_recording(path), "quadrotor-hardware", settings)
    assert set(results.status[1:]) == {"updated"} and results.goal_distance()[-1] < 0.03
    model = get_model("quadrotor-hardware")
    assert model.unmeasured_start_variance().tolist() == [1.0] * 6 + [0.01] * 7


def test_a_models_horizon_limit_allows_the_resampling_overhang_and_checks_a_users_model(tmp_path):
    """The resampled steps may reach half a recorded period past the data: a log of exactly the
    model's limit replayed at a small dt kept one step too many and was refused; its final time
    is now the last step within the limit. A user's model is checked before its limit is used."""
    from oip_drake.models.point_mass import PlanarPointMass

    class ShortLived(PlanarPointMass):
        max_horizon_seconds = 2.0

    times = np.arange(0.0, 2.0 + 1e-9, 0.1)  # 10 Hz, 2 s
    positions = np.column_stack([0.5 * times, -0.25 * times, np.zeros(times.size)])
    path = write_recording(tmp_path / "short.csv", times, positions, np.zeros((times.size, 3)))
    results = replay(path, ShortLived(), ReplaySettings(dt=0.05))
    assert results.horizon == 40 and results.steps == 40
    with pytest.raises(ValueError, match=r"^horizon: a horizon of 41 steps"):
        replay(path, ShortLived(), ReplaySettings(dt=0.05, horizon=41))

    class Broken(PlanarPointMass):
        max_horizon_seconds = "15"

    with pytest.raises(ValueError, match="max_horizon_seconds: expected None or a positive number"):
        replay(path, Broken(), ReplaySettings(dt=0.05))
