"""Scenario files: the reference scenarios, JSON round trips and validation."""

from __future__ import annotations

import copy
import json
import math
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from oip_drake.diagrams import simulate, structure_key
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
from oip_drake.models import get_model
from oip_drake.scenarios import (
    REFERENCE_SCENARIOS,
    FilterSpec,
    InitialGuessSpec,
    NoiseSpec,
    Scenario,
    ScenarioError,
    load_scenario,
    reference_scenario,
    save_scenario,
)

# --- reference scenarios ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["r2", "r3", "r4"])
def test_reference_round_trip_through_a_file(name, tmp_path):
    scenario = reference_scenario(name)
    path = save_scenario(scenario, tmp_path / f"{name}.json")
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert load_scenario(path) == scenario
    assert load_scenario(str(path)) == scenario
    assert Scenario.from_dict(json.loads(text)) == scenario
    assert load_scenario(name) == scenario
    assert load_scenario(name.upper()) == scenario


def _common_reference_settings(scenario: Scenario) -> None:
    assert scenario.model == "quadrotor"
    assert scenario.dt == 0.15
    assert scenario.initial_state is None and scenario.true_theta is None
    assert scenario.noise == NoiseSpec(kind="normal", sigma=0.0, seed=0)
    assert scenario.filter == FilterSpec(P0=1e-7, P0_goal_position=1e-4, R=1e-7, Q=0.0, floor=1e-8)
    assert scenario.residual_convention == "paper"
    model = scenario.model_instance()
    np.testing.assert_array_equal(
        scenario.true_theta_array(), [1, 1, 1, 1, 0.4, 0.01, 0.1, 10, 1, 5, 1, *[0] * 6, 1, *[0] * 6]
    )
    x0 = np.zeros(13)
    x0[6] = 1.0
    np.testing.assert_array_equal(scenario.initial_state_array(), x0)
    theta0 = scenario.initial_theta()
    np.testing.assert_array_equal(theta0[:11], [1, 1, 1, 1, 0.4, 0.01, 0.1, 10, 1, 5, 1])
    np.testing.assert_array_equal(theta0[11:], [0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    settings_ = scenario.filter_settings()
    assert isinstance(settings_, FilterSettings)
    expected_p0 = np.full(24, 1e-7)
    expected_p0[11:14] = 1e-4
    np.testing.assert_array_equal(np.diag(settings_.initial_covariance), expected_p0)
    np.testing.assert_array_equal(settings_.measurement_covariance, 1e-7 * np.eye(13))
    assert settings_.process_covariance is None
    assert settings_.floor == 1e-8
    for _, goal in scenario.goal_schedule_full():
        assert goal.shape == (model.goal_size,)
        np.testing.assert_array_equal(goal[3:], [0, 0, 0, 1, 0, 0, 0, 0, 0, 0])


def test_reference_r2_matches_its_documented_definition():
    r2 = reference_scenario("r2")
    _common_reference_settings(r2)
    assert r2.horizon == 100 and r2.memory == 10
    assert r2.goal_schedule == ((0, (2.0, 10.0, 1.0)), (20, (10.0, 5.0, 1.0)), (60, (10.0, 10.0, 1.0)))
    reproduction = r2.with_overrides(residual_convention="reference-code")
    assert reproduction.residual_convention == "reference-code"
    assert reproduction.with_overrides(residual_convention="paper") == r2


def test_reference_r3_r4_match_their_documented_definitions():
    r3, r4 = reference_scenario("r3"), reference_scenario("r4")
    _common_reference_settings(r3)
    _common_reference_settings(r4)
    schedule = ((0, (2.0, 10.0, 1.0)), (50, (10.0, 8.0, 1.0)), (80, (0.0, 5.0, 1.0)))
    assert r3.horizon == 120 and r3.memory is None and r3.goal_schedule == schedule
    assert r4.horizon == 120 and r4.memory == 10 and r4.goal_schedule == schedule
    assert r4 == r3.with_overrides(memory=10, name=r4.name)
    assert set(REFERENCE_SCENARIOS) == {"r2", "r3", "r4", "r2-noisy"}
    assert reference_scenario(r3.name) == r3


def test_unknown_reference_name_and_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match=r"^scenario: unknown reference scenario 'r9'"):
        reference_scenario("r9")
    missing = tmp_path / "missing.json"
    with pytest.raises(ScenarioError, match=re.escape(str(missing))):
        load_scenario(missing)
    broken = tmp_path / "broken.json"
    broken.write_text('{"horizon": 10,')
    with pytest.raises(ScenarioError, match=re.escape(str(broken)) + ": invalid JSON"):
        load_scenario(broken)
    duplicate = tmp_path / "duplicate.json"
    duplicate.write_text('{"horizon": 10, "horizon": 11}')
    with pytest.raises(ScenarioError, match="duplicate key 'horizon'"):
        load_scenario(duplicate)
    invalid = tmp_path / "invalid.json"
    invalid.write_text(json.dumps({**reference_scenario("r2").to_dict(), "dt": -1}))
    with pytest.raises(ScenarioError, match=r"^dt: .*\(in .*invalid\.json\)$"):
        load_scenario(invalid)
    nan_file = tmp_path / "nan.json"
    nan_file.write_text(json.dumps({**reference_scenario("r2").to_dict(), "dt": float("nan")}))
    with pytest.raises(ScenarioError, match=r"^dt: "):
        load_scenario(nan_file)


def test_minimal_file_gets_the_defaults():
    scenario = Scenario.from_dict(
        {"horizon": 30, "memory": None, "goal_schedule": [{"step": 0, "goal": [1, 2, 3]}]}
    )
    assert scenario.model == "quadrotor" and scenario.dt == 0.15
    assert scenario.filter == FilterSpec() and scenario.noise == NoiseSpec()
    assert scenario.initial_guess == InitialGuessSpec()
    assert scenario.residual_convention == "paper"
    assert scenario.goal_schedule == ((0, (1.0, 2.0, 3.0)),)


def test_initial_guess_spread_and_goal():
    base = reference_scenario("r2")
    spread = base.with_overrides(initial_guess={"relative_spread": 0.25, "seed": 1, "goal": [1, 2, 3]})
    theta = spread.initial_theta()
    truth = base.true_theta_array()
    u = np.random.default_rng(1).uniform(size=11)
    np.testing.assert_allclose(theta[:11], truth[:11] * (1 + 0.25 * 2 * (u - 0.5)))
    assert np.all(np.abs(theta[:11] / truth[:11] - 1) <= 0.25)
    np.testing.assert_array_equal(theta[11:14], [1, 2, 3])
    np.testing.assert_array_equal(theta[14:], [0, 0, 0, 1, 0, 0, 0, 0, 0, 0])
    full_goal = list(range(13))
    assert base.with_overrides(initial_guess={"goal": full_goal}).initial_theta()[11:].tolist() == full_goal
    explicit = base.with_overrides(initial_guess={"theta": list(range(1, 25))})
    assert explicit.initial_theta().tolist() == list(range(1, 25))
    assert Scenario.from_dict(explicit.to_dict()) == explicit


def test_diagonal_filter_settings():
    base = reference_scenario("r2")
    p0 = [float(i + 1) for i in range(24)]
    r = [0.5] * 13
    scenario = Scenario.from_dict({**base.to_dict(), "filter": {"P0": p0, "R": r}})
    assert scenario.filter.P0_goal_position is None
    settings_ = scenario.filter_settings()
    np.testing.assert_array_equal(np.diag(settings_.initial_covariance), p0)
    np.testing.assert_array_equal(settings_.measurement_covariance, 0.5 * np.eye(13))
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    noisy = base.with_overrides(filter={"P0": 0.0, "P0_goal_position": 0.01, "R": 0.5, "Q": 1e-9})
    settings_ = noisy.filter_settings()
    assert np.count_nonzero(np.diag(settings_.initial_covariance)) == 3
    np.testing.assert_array_equal(settings_.process_covariance, 1e-9 * np.eye(24))
    walking = base.with_overrides(filter={**base.filter.to_dict(), "Q_goal_position": 1e-4})
    assert Scenario.from_dict(json.loads(walking.to_json())) == walking
    model = get_model("quadrotor")
    positions = [model.parameter_layout.goal_slice.start + i for i in model.goal_position_indices]
    expected = np.zeros(24)
    expected[positions] = 1e-4
    np.testing.assert_array_equal(walking.filter_settings().process_covariance, np.diag(expected))
    assert "Q_goal_position" not in base.to_dict()["filter"]  # None is not written


def test_a_goal_walk_follows_the_goal_switches_of_r4():
    """R4 (switches at 50 and 80): the default goal random walk (1e-4 on the goal's position
    entries, the same as filter.Q_goal_position = 1e-4) keeps a goal variance with which the
    estimate follows each switch; filter.Q_goal_position = 0 holds the goal constant. Measured:
    the mean err13 over the 10 steps after the first switch 41.8 against 109 with a constant
    goal, and the final err13 1.6e-4 against 0.0106."""
    base = reference_scenario("r4")
    walking = simulate(base)
    explicit = simulate(base.with_overrides(filter={**base.filter.to_dict(), "Q_goal_position": 1e-4}))
    constant = simulate(base.with_overrides(filter={**base.filter.to_dict(), "Q_goal_position": 0.0}))
    np.testing.assert_array_equal(walking.goal_estimate, explicit.goal_estimate)
    after = {name: run.goal_error[50:60].mean() for name, run in (("walk", walking), ("constant", constant))}
    assert after["walk"] < 0.6 * after["constant"]
    assert walking.goal_error[-1] < 0.1 * constant.goal_error[-1]
    assert "skipped" not in " ".join(walking.status)


def test_point_mass_scenario():
    scenario = Scenario(
        model="point-mass",
        horizon=20,
        memory=5,
        goal_schedule=[(0, [1, 2]), (10, [3, 4, 0, 0])],
        initial_guess=InitialGuessSpec(goal=(0.5, 0.5)),
    )
    model = get_model("point-mass")
    assert [goal.tolist() for _, goal in scenario.goal_schedule_full()] == [[1, 2, 0, 0], [3, 4, 0, 0]]
    theta = scenario.initial_theta()
    assert theta.shape == (model.parameter_size,)
    np.testing.assert_array_equal(theta[model.parameter_layout.goal_slice], [0.5, 0.5, 0, 0])
    assert Scenario.from_dict(json.loads(scenario.to_json())) == scenario


def test_with_overrides_validates_again():
    base = reference_scenario("r2")
    with pytest.raises(ScenarioError, match=r"^horizon: "):
        base.with_overrides(horizon=0)
    with pytest.raises(ScenarioError, match=r"^goal_schedule\[2\]\.step: "):
        base.with_overrides(horizon=50)
    with pytest.raises(ScenarioError, match=r"^scenario: unknown field 'horizn'"):
        base.with_overrides(horizn=10)
    with pytest.raises(ScenarioError, match=r"^noise\.kind: "):
        base.with_overrides(noise={"kind": "laplace"})


# --- bad inputs, table-driven ----------------------------------------------------------------------

DELETE = object()


def _set_path(data, path, value):
    """Sets (or deletes, for DELETE) ``path`` like "noise.sigma" or "goal_schedule[1].goal[0]"."""
    tokens = re.findall(r"[^.\[\]]+|\[\d+\]", path)
    keys = [int(token[1:-1]) if token.startswith("[") else token for token in tokens]
    target = data
    for key in keys[:-1]:
        target = target[key]
    if value is DELETE:
        del target[keys[-1]]
    else:
        target[keys[-1]] = value


BAD_INPUTS = [
    # (path to change, new value, expected start of the message)
    ("foo", 1, "scenario: unknown key 'foo'"),
    ("noise.sd", 0.1, "noise: unknown key 'sd'"),
    ("filter.P1", 0.1, "filter: unknown key 'P1'"),
    ("initial_guess.spread", 0.1, "initial_guess: unknown key 'spread'"),
    ("goal_schedule[0].time", 0, "goal_schedule[0]: unknown key 'time'"),
    ("horizon", DELETE, "scenario: missing required key 'horizon'"),
    ("goal_schedule[1].goal", DELETE, "goal_schedule[1]: missing required key 'goal'"),
    ("name", 3, "name:"),
    ("model", "helicopter", "model:"),
    ("model", None, "model:"),
    ("dt", 0, "dt:"),
    ("dt", -0.1, "dt:"),
    ("dt", "0.15", "dt:"),
    ("dt", True, "dt:"),
    ("dt", None, "dt:"),
    ("dt", math.inf, "dt:"),
    ("horizon", 1, "horizon:"),
    ("horizon", 100.0, "horizon:"),
    ("horizon", True, "horizon:"),
    ("horizon", "100", "horizon:"),
    ("memory", 0, "memory:"),
    ("memory", 2.5, "memory:"),
    ("memory", False, "memory:"),
    ("memory", "adaptiv", "memory:"),
    ("memory", {"adaptive": {"speed": 1}}, "memory.adaptive: unknown key 'speed'"),
    ("memory", {"adaptive": {"min_memory": 0}}, "memory.adaptive: min_memory"),
    ("memory", {"adaptive": {"drift": -1.0}}, "memory.adaptive: drift"),
    ("memory", {"adaptive": {"inflated_entries": "all"}}, "memory.adaptive: inflated_entries"),
    ("memory", {"fast": {}}, "memory: unknown key 'fast'"),
    ("initial_state", [0.0] * 12, "initial_state: expected 13 numbers, got 12"),
    ("initial_state", [0.0] * 12 + [math.nan], "initial_state[12]:"),
    ("initial_state", "hover", "initial_state:"),
    ("true_theta", [1.0] * 23, "true_theta: expected 24 numbers, got 23"),
    ("true_theta", [1.0] * 23 + [None], "true_theta[23]:"),
    ("goal_schedule", [], "goal_schedule:"),
    ("goal_schedule", {"step": 0}, "goal_schedule:"),
    ("goal_schedule[0]", [0, [1, 2, 3]], "goal_schedule[0]:"),
    ("goal_schedule[0].step", 1, "goal_schedule[0].step:"),
    ("goal_schedule[1].step", 0, "goal_schedule[1].step:"),
    ("goal_schedule[2].step", 20, "goal_schedule[2].step:"),
    ("goal_schedule[2].step", 100, "goal_schedule[2].step:"),
    ("goal_schedule[1].step", -5, "goal_schedule[1].step:"),
    ("goal_schedule[1].goal", [1, 2], "goal_schedule[1].goal: expected 3 or 13 numbers, got 2"),
    ("goal_schedule[1].goal", [1, 2, math.nan], "goal_schedule[1].goal[2]:"),
    ("goal_schedule[1].goal", [1, 2, True], "goal_schedule[1].goal[2]:"),
    ("noise.kind", "laplace", "noise.kind:"),
    ("noise.sigma", -1, "noise.sigma: expected a number >= 0, got -1"),
    ("noise.sigma", None, "noise.sigma:"),
    ("noise.seed", -1, "noise.seed:"),
    ("noise.seed", 1.5, "noise.seed:"),
    ("noise", [], "noise:"),
    ("initial_guess.relative_spread", 1.0, "initial_guess.relative_spread:"),
    ("initial_guess.relative_spread", -0.1, "initial_guess.relative_spread:"),
    ("initial_guess.seed", "one", "initial_guess.seed:"),
    ("initial_guess.goal", [1, 2, 3, 4], "initial_guess.goal: expected 3 or 13 numbers, got 4"),
    ("initial_guess", {"theta": [1.0] * 23}, "initial_guess.theta: expected 24 numbers, got 23"),
    ("initial_guess", {"theta": [1.0] * 24, "goal": None, "seed": 1}, "initial_guess: give either"),
    ("initial_guess", {"theta": "all"}, "initial_guess.theta:"),
    ("filter.P0", -1e-7, "filter.P0:"),
    ("filter", {"P0": [1e-7] * 23}, "filter.P0: expected a number or 24 numbers, got 23"),
    ("filter.P0_goal_position", -1, "filter.P0_goal_position:"),
    ("filter.R", 0, "filter.R:"),
    ("filter.R", [1e-7] * 12 + [-1e-7], "filter.R[12]:"),
    ("filter.R", [1e-7] * 12, "filter.R:"),
    ("filter.Q", -1, "filter.Q:"),
    ("filter.floor", -1e-8, "filter.floor:"),
    ("filter.floor", math.nan, "filter.floor:"),
    ("filter.relative_floor", -0.01, "filter.relative_floor:"),
    ("filter.relative_floor", 1.0, "filter.relative_floor: expected a number in [0, 1)"),
    ("filter.relative_floor", "3 %", "filter.relative_floor:"),
    ("filter.Q_start", -1e-9, "filter.Q_start:"),
    ("filter.Q_goal_position", -1e-9, "filter.Q_goal_position:"),
    ("filter.Q_goal_position", "1e-4", "filter.Q_goal_position:"),
    ("filter.Q_goal_position", [1e-4] * 3, "filter.Q_goal_position:"),
    ("filter.Q_start", [1e-4] * 12, "filter.Q_start: expected a number or 13 numbers"),
    ("filter.start_hypothesis_steps", -1, "filter.start_hypothesis_steps: expected an integer >= 0"),
    ("filter.start_hypothesis_steps", 2.5, "filter.start_hypothesis_steps:"),
    ("filter.start_hypothesis_steps", "10", "filter.start_hypothesis_steps:"),
    ("filter.start_process_boost", "yes", "filter.start_process_boost: expected a JSON object"),
    ("filter.start_process_boost", {"window": 20}, "filter.start_process_boost: unknown key 'window'"),
    ("filter.start_process_boost", {"threshold": 0}, "filter.start_process_boost.threshold:"),
    ("filter.start_process_boost", {"history": 1}, "filter.start_process_boost.history:"),
    ("filter.start_process_boost", {"steps": 2.5}, "filter.start_process_boost.steps:"),
    ("filter.start_process_boost", {"smooth_scale": 1.5}, "filter.start_process_boost.smooth_scale:"),
    ("filter.start_process_boost", {"smooth_scale": -0.1}, "filter.start_process_boost.smooth_scale:"),
    ("filter.start_process_boost", {"smooth_scale": "0.1"}, "filter.start_process_boost.smooth_scale:"),
    ("filter.start_process_boost", {"smooth_ratio": 0}, "filter.start_process_boost.smooth_ratio:"),
    ("residual_convention", "ref", "residual_convention:"),
    ("residual_convention", None, "residual_convention:"),
    # values a new user mistyped: each fails before the run, naming the field
    ("horizon", 10**9, "horizon: 1000000000 steps would need about"),
    ("dt", 1e-300, "dt: expected a number in [0.001, 0.5] s for model 'quadrotor', got 1e-300"),
    ("dt", 100, "dt: expected a number in [0.001, 0.5] s for model 'quadrotor', got 100"),
    (
        "goal_schedule[0].goal",
        [1e300, 0, 0],
        "goal_schedule[0].goal[0]: expected a magnitude <= 1e+06, got 1e+300",
    ),
    ("initial_state", [1e300] + [0.0] * 12, "initial_state[0]:"),
    ("true_theta", [1e300] + [1.0] * 23, "true_theta[0]:"),
    ("initial_guess.goal", [0, 0, -1e300], "initial_guess.goal[2]:"),
    ("filter.P0", 1e300, "filter.P0: expected a magnitude <= 1e+06, got 1e+300"),
    ("filter.P0_goal_position", 1e300, "filter.P0_goal_position:"),
    ("filter.R", 1e300, "filter.R:"),
    ("filter.Q", 1e300, "filter.Q:"),
    ("noise.sigma", 1e300, "noise.sigma:"),
    # found by a review as a user: each crashed at run time or wrote outside out/
    ("name", "../escaped", "name: expected a folder name"),
    ("name", "", "name: expected a folder name"),
    ("name", ".hidden", "name: expected a folder name"),
    ("filter.floor", 1e300, "filter.floor: expected a magnitude <= 1e+06"),
    ("noise.seed", 2**70, "noise.seed: expected an integer below 4503599627370496"),
    ("true_theta", [1.0] * 3 + [0.0] + [1.0] * 20, "true_theta: the model's dynamics are not finite"),
    ("true_theta", [-1.0] * 24, "true_theta[0]: expected a number >= 0 (Jx"),
    ("initial_guess", {"theta": None}, "initial_guess.theta: expected a list of numbers, got null"),
]


def _valid_dict() -> dict:
    data = reference_scenario("r2").to_dict()
    data["initial_state"] = list(reference_scenario("r2").initial_state_array())
    data["true_theta"] = list(reference_scenario("r2").true_theta_array())
    data["initial_guess"] = {"relative_spread": 0.1, "seed": 3, "goal": [0.0, 0.0, 0.0]}
    return data


@pytest.mark.parametrize(
    ("path", "value", "expected"), BAD_INPUTS, ids=[f"{p}={v!r}"[:40] for p, v, _ in BAD_INPUTS]
)
def test_bad_input_names_the_field(path, value, expected):
    data = _valid_dict()
    Scenario.from_dict(copy.deepcopy(data))  # the unchanged dict is valid
    _set_path(data, path, value)
    with pytest.raises(ScenarioError) as info:
        Scenario.from_dict(data)
    assert str(info.value).startswith(expected), str(info.value)


def test_theta_and_spread_are_exclusive():
    data = _valid_dict()
    data["initial_guess"] = {"theta": [1.0] * 24, "seed": 0}
    with pytest.raises(ScenarioError, match=r"^initial_guess: give either 'theta'"):
        Scenario.from_dict(data)
    with pytest.raises(ScenarioError, match=r"^initial_guess: "):
        InitialGuessSpec(theta=(1.0,) * 24, relative_spread=0.1)


def test_top_level_must_be_an_object():
    for value in ([], None, "r2", 3, 1.5):
        with pytest.raises(ScenarioError, match=r"^scenario: expected a JSON object"):
            Scenario.from_dict(value)


def test_p0_list_with_goal_position_is_an_error():
    with pytest.raises(ScenarioError, match=r"^filter\.P0_goal_position: must be null"):
        FilterSpec(P0=(1e-7,) * 24)
    data = _valid_dict()
    data["filter"] = {"P0": [1e-7] * 24, "P0_goal_position": 1e-4}
    with pytest.raises(ScenarioError, match=r"^filter\.P0_goal_position: "):
        Scenario.from_dict(data)


# --- property tests --------------------------------------------------------------------------------

finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)
non_negative = st.floats(min_value=0.0, max_value=1e3, allow_nan=False)
positive = st.floats(min_value=1e-12, max_value=1e3, allow_nan=False)
seeds = st.integers(min_value=0, max_value=2**63)
noise_seeds = st.integers(min_value=0, max_value=2**52 - 1)
#: theta's physical parameters and weights are > 0 (the goal entries may be any number).
theta_entries = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False)
folder_names = st.text(alphabet=st.characters(blacklist_characters="/\\.", blacklist_categories=("Cs",)),
                       min_size=1, max_size=20)  # fmt: skip


@st.composite
def scenarios(draw):
    model_name = draw(st.sampled_from(["quadrotor", "point-mass"]))
    model = get_model(model_name)
    n, s, g, gp = model.state_size, model.parameter_size, model.goal_size, len(model.goal_position_indices)
    horizon = draw(st.integers(min_value=2, max_value=300))
    steps = sorted(draw(st.sets(st.integers(min_value=1, max_value=horizon - 1), max_size=4)))
    goals = [
        tuple(draw(st.lists(finite, min_size=size, max_size=size)))
        for size in draw(st.lists(st.sampled_from([gp, g]), min_size=len(steps) + 1, max_size=len(steps) + 1))
    ]
    vector = lambda size: st.none() | st.lists(finite, min_size=size, max_size=size).map(tuple)  # noqa: E731
    if draw(st.booleans()):
        guess = InitialGuessSpec(theta=draw(st.lists(theta_entries, min_size=s, max_size=s).map(tuple)))
    else:
        guess_goal = draw(
            st.none() | st.sampled_from([gp, g]).flatmap(lambda k: st.lists(finite, min_size=k, max_size=k))
        )
        guess = InitialGuessSpec(
            relative_spread=draw(st.floats(min_value=0.0, max_value=0.999)),
            seed=draw(seeds),
            goal=None if guess_goal is None else tuple(guess_goal),
        )
    if draw(st.booleans()):
        p0, p0_goal = draw(non_negative), draw(st.none() | non_negative)
    else:
        p0, p0_goal = tuple(draw(st.lists(non_negative, min_size=s, max_size=s))), None
    r = draw(positive | st.lists(positive, min_size=n, max_size=n).map(tuple))
    return Scenario(
        name=draw(folder_names),
        model=model_name,
        dt=draw(st.floats(min_value=model.dt_range[0], max_value=model.dt_range[1])),
        horizon=horizon,
        memory=draw(st.none() | st.integers(min_value=1, max_value=400)),
        initial_state=draw(vector(n)),
        true_theta=draw(st.none() | st.lists(theta_entries, min_size=s, max_size=s).map(tuple)),
        goal_schedule=tuple(zip([0, *steps], goals)),
        noise=NoiseSpec(
            kind=draw(st.sampled_from(["normal", "uniform"])),
            sigma=draw(non_negative),
            seed=draw(noise_seeds),
        ),
        initial_guess=guess,
        filter=FilterSpec(
            P0=p0,
            P0_goal_position=p0_goal,
            R=r,
            Q=draw(non_negative),
            floor=draw(non_negative),
            relative_floor=draw(st.none() | st.floats(min_value=0.0, max_value=0.99)),
            Q_start=draw(st.none() | non_negative),
            start_hypothesis_steps=draw(st.none() | st.integers(min_value=0, max_value=50)),
        ),
        residual_convention=draw(st.sampled_from(["paper", "reference-code"])),
    )


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_round_trip_of_generated_scenarios(scenario):
    text = scenario.to_json()
    assert Scenario.from_dict(json.loads(text)) == scenario
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    assert json.loads(text) == scenario.to_dict()
    model = scenario.model_instance()
    assert scenario.initial_theta(model).shape == (model.parameter_size,)
    assert len(scenario.goal_schedule_full(model)) == len(scenario.goal_schedule)
    assert scenario.filter_settings(model).initial_covariance.shape == (model.parameter_size,) * 2


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats()
    | st.sampled_from([0, 1, 2, 3, 4, 13, 24, -1, 0.5, 1e400, "quadrotor", "uniform", "reference-code"])
    | st.text(max_size=5),
    lambda children: (
        st.lists(children, max_size=26) | st.dictionaries(st.text(max_size=5), children, max_size=3)
    ),
    max_leaves=30,
)


def _paths(data, prefix=()):
    """Every (container path, key) in a nested JSON value."""
    found = []
    if isinstance(data, dict):
        items = data.items()
    elif isinstance(data, list):
        items = enumerate(data)
    else:
        return found
    for key, value in items:
        found.append((prefix, key))
        found.extend(_paths(value, (*prefix, key)))
    return found


def _container(data, prefix):
    for key in prefix:
        data = data[key]
    return data


@st.composite
def corrupted_dicts(draw):
    base = draw(st.sampled_from(["r2", "r3", "valid", "generated"]))
    if base == "valid":
        data = _valid_dict()
    elif base == "generated":
        data = draw(scenarios()).to_dict()
    else:
        data = reference_scenario(base).to_dict()
    for _ in range(draw(st.integers(min_value=1, max_value=4))):
        paths = _paths(data)
        operation = draw(st.sampled_from(["delete", "replace", "add"]))
        if not paths:
            break
        prefix, key = draw(st.sampled_from(paths))
        container = _container(data, prefix)
        if operation == "delete":
            del container[key]
        elif operation == "replace":
            container[key] = draw(json_values)
        else:
            targets = [data] + [
                c for c in (_container(data, (*p, k)) for p, k in paths) if isinstance(c, dict)
            ]
            target = draw(st.sampled_from(targets))
            target[draw(st.text(min_size=1, max_size=8))] = draw(json_values)
    return data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(corrupted_dicts())
def test_corrupted_dicts_give_a_scenario_or_a_scenario_error(data):
    try:
        scenario = Scenario.from_dict(copy.deepcopy(data))
    except ScenarioError as error:
        message = str(error)
        assert re.match(r"^[A-Za-z_][\w.\[\]]*: ", message), message
        return
    # Still valid: it resolves and round-trips.
    assert Scenario.from_dict(json.loads(scenario.to_json())) == scenario
    model = scenario.model_instance()
    scenario.initial_theta(model)
    scenario.goal_schedule_full(model)
    scenario.filter_settings(model)


@settings(max_examples=50, deadline=None)
@given(st.text(max_size=40) | st.binary(max_size=40))
def test_any_file_content_gives_a_scenario_or_a_scenario_error(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("files") / "scenario.json"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    try:
        load_scenario(path)
    except ScenarioError:
        pass


def test_q_start_sets_the_start_drift_on_the_measured_entries_and_reaches_the_estimator():
    base = reference_scenario("r2").with_overrides(measurement="position")
    scenario = base.with_overrides(filter={**base.filter.to_dict(), "Q_start": [1e-4, 2e-4, 0.0]})
    expected = np.zeros((13, 13))
    expected[[0, 1, 2], [0, 1, 2]] = [1e-4, 2e-4, 0.0]
    np.testing.assert_array_equal(scenario.filter_settings().start_process_covariance, expected)
    estimator = ShiftingHorizonEstimator(
        scenario.model_instance(), dt=scenario.dt, horizon=scenario.horizon, memory=scenario.memory,
        initial_theta=scenario.initial_theta(), filter_settings=scenario.filter_settings(),
        measurement=scenario.measurement,
    )  # fmt: skip
    np.testing.assert_array_equal(estimator.filter_settings.start_process_covariance, expected)
    default = ShiftingHorizonEstimator(
        base.model_instance(), dt=base.dt, horizon=base.horizon, memory=base.memory,
        initial_theta=base.initial_theta(), filter_settings=base.filter_settings(),
        measurement=base.measurement,
    )  # fmt: skip
    assert not np.array_equal(default.filter_settings.start_process_covariance, expected)
    assert Scenario.from_dict(scenario.to_dict()) == scenario and "Q_start" not in base.to_dict()["filter"]
    assert structure_key(scenario) != structure_key(base)
    # A scalar is the diagonal on the measured entries only, also for indices with gaps; 0 is allowed.
    for measurement, value in (("position", 3e-4), ([0, 5, 7], 3e-4), ("full", 0.0)):
        spaced = base.with_overrides(
            measurement=measurement, filter={**base.filter.to_dict(), "Q_start": value}
        )
        indices = list(spaced.measurement_indices())
        expected = np.zeros((13, 13))
        expected[indices, indices] = value
        np.testing.assert_array_equal(spaced.filter_settings().start_process_covariance, expected)
    for bad in ([1.0, 2.0], -1e-3):
        with pytest.raises(ScenarioError, match=r"filter\.Q_start"):
            base.with_overrides(filter={**base.filter.to_dict(), "Q_start": bad})


def test_start_hypothesis_steps_reach_the_estimator_and_round_trip():
    base = reference_scenario("r2")
    assert "start_hypothesis_steps" not in base.to_dict()["filter"]
    assert base.filter_settings().start_hypothesis_steps == FilterSettings.start_hypothesis_steps == 10
    for steps in (0, 3):
        scenario = base.with_overrides(filter={**base.filter.to_dict(), "start_hypothesis_steps": steps})
        assert scenario.filter_settings().start_hypothesis_steps == steps
        assert Scenario.from_dict(scenario.to_dict()) == scenario
        assert scenario.to_dict()["filter"]["start_hypothesis_steps"] == steps
        assert structure_key(scenario) != structure_key(base)  # no shared diagram with the default


def test_r_start_sets_the_start_noise_covariance_and_round_trips():
    base = reference_scenario("r2")
    assert base.filter_settings().start_noise_covariance is None
    scenario = base.with_overrides(filter={**base.filter.to_dict(), "R_start": 1e-10})
    np.testing.assert_array_equal(scenario.filter_settings().start_noise_covariance, 1e-10 * np.eye(13))
    assert Scenario.from_dict(scenario.to_dict()) == scenario and "R_start" not in base.to_dict()["filter"]
    with pytest.raises(ScenarioError, match=r"filter\.R_start"):
        base.with_overrides(filter={**base.filter.to_dict(), "R_start": [1.0, 2.0]})
    with pytest.raises(ScenarioError, match=r"filter\.R_start"):
        base.with_overrides(filter={**base.filter.to_dict(), "R_start": 0.0})


def test_a_guess_with_a_zero_mass_is_refused_before_the_run():
    """A guess of 0 for a mass divides the first OCP's dynamics by zero (every update was
    skipped); a zero drag or weight is a valid value. (Not in the schema table: a schema cannot
    see either.)"""
    data = _valid_dict()
    data["initial_guess"] = {"theta": [1.0] * 3 + [0.0] + [1.0] * 20}
    with pytest.raises(ScenarioError, match=r"^initial_guess\.theta: the model's dynamics are not finite"):
        Scenario.from_dict(data)
    frictionless = Scenario(
        model="point-mass", horizon=30, memory=10, goal_schedule=[(0, (3.0, -2.0))],
        true_theta=(1.0, 0.0, 0.1, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    )  # fmt: skip
    assert frictionless.true_theta[1] == 0.0


def test_noise_from_a_step_at_or_past_the_horizon_is_refused():
    data = _valid_dict()
    data["noise"] = {"kind": "normal", "sigma": 0.1, "first_step": data["horizon"]}
    with pytest.raises(ScenarioError, match=r"^noise\.first_step: expected a step < horizon"):
        Scenario.from_dict(data)
    data["noise"]["sigma"] = 0.0  # no noise: first_step has no effect
    Scenario.from_dict(data)
