"""Bad input at every public entry point: the error's type, and a message naming the argument.

Scenario files have their own table (tests/test_scenarios.py); this one covers the models, the
solvers, the filter settings, the estimator, the LeafSystems, the diagram builders and the CLI.
"""

from dataclasses import replace

import numpy as np
import pytest
from conftest import default_guess
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from oip_drake.cli import main
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
from oip_drake.models import get_model
from oip_drake.models.quadrotor import Quadrotor
from oip_drake.ocp import NewtonOCPSolver, NewtonOptions
from oip_drake.ocp_program import MathematicalProgramOCPSolver
from oip_drake.systems import IntentionEstimator
from oip_drake.systems.agent import GoalSwitchingAgent
from oip_drake.systems.noise import ObservationNoise
from oip_drake.systems.plant import ModelPlant

Q = get_model("quadrotor")
THETA = Q.default_theta()
GOAL = Q.goal_from_position((1.0, 2.0, 1.0))
SETTINGS = FilterSettings.from_scalars(Q)


def estimator(**overrides):
    arguments = dict(
        model=Q, dt=0.15, horizon=100, memory=10, initial_theta=default_guess(Q), filter_settings=SETTINGS
    )
    arguments.update(overrides)
    return ShiftingHorizonEstimator(**arguments)


def leaf_estimator(**overrides):
    arguments = dict(
        model=Q, dt=0.15, horizon=100, memory=10, filter_settings=SETTINGS, initial_theta=default_guess(Q)
    )
    arguments.update(overrides)
    return IntentionEstimator(**arguments)


def settings(P0=None, R=None, Q_=None, floor=1e-8):
    return FilterSettings(
        initial_covariance=np.eye(24) if P0 is None else P0,
        measurement_covariance=np.eye(13) if R is None else R,
        process_covariance=Q_,
        floor=floor,
    )


def _plant_and_context():
    plant = ModelPlant(Q, 0.15)
    return plant, plant.CreateDefaultContext()


def _set_plant_parameters(p):
    plant, context = _plant_and_context()
    plant.set_dynamics_parameters(context, p)


def _set_plant_state(x):
    plant, context = _plant_and_context()
    plant.set_state(context, x)


def connect_full_state_to_position_estimator():
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.zeros(13)))
    system = builder.AddSystem(
        leaf_estimator(
            measurement="position", filter_settings=FilterSettings.from_scalars(Q, measurement_size=3)
        )
    )
    builder.Connect(source.get_output_port(0), system.GetInputPort("observation"))


BAD_INPUTS = [
    # models
    ("model gravity NaN", lambda: Quadrotor(gravity=float("nan")), ValueError, "gravity"),
    ("model gravity negative", lambda: Quadrotor(gravity=-9.81), ValueError, "gravity"),
    ("unknown model", lambda: get_model("helicopter"), ValueError, "model"),
    # Newton solver
    ("solver dt zero", lambda: NewtonOCPSolver(Q, 0.0), ValueError, "dt"),
    ("solver model type", lambda: NewtonOCPSolver("quadrotor", 0.15), TypeError, "model"),
    ("solver options type", lambda: NewtonOCPSolver(Q, 0.15, options={}), TypeError, "options"),
    ("options tolerance", lambda: NewtonOptions(gradient_tolerance=0.0), ValueError, "gradient_tolerance"),
    ("options iterations", lambda: NewtonOptions(max_iterations=0), ValueError, "max_iterations"),
    (
        "options warm iterations",
        lambda: NewtonOptions(warm_max_iterations=0),
        ValueError,
        "warm_max_iterations",
    ),
    (
        "solve theta size",
        lambda: NewtonOCPSolver(Q, 0.15).solve(THETA[:5], np.zeros(13), 10),
        ValueError,
        "theta",
    ),
    (
        "solve start NaN",
        lambda: NewtonOCPSolver(Q, 0.15).solve(THETA, np.full(13, np.nan), 10),
        ValueError,
        "initial_state",
    ),
    ("solve horizon", lambda: NewtonOCPSolver(Q, 0.15).solve(THETA, np.zeros(13), 0), ValueError, "horizon"),
    (
        "solve controls shape",
        lambda: NewtonOCPSolver(Q, 0.15).solve(THETA, np.zeros(13), 10, initial_controls=np.zeros((3, 4))),
        ValueError,
        "initial_controls",
    ),
    (
        "program solver name",
        lambda: MathematicalProgramOCPSolver(Q, 0.15, solver="cplex"),
        ValueError,
        "solver",
    ),
    # filter settings
    ("P0 indefinite", lambda: estimator(filter_settings=settings(P0=-np.eye(24))), ValueError, "P0"),
    (
        "P0 asymmetric",
        lambda: estimator(filter_settings=settings(P0=np.triu(np.ones((24, 24))))),
        ValueError,
        "P0",
    ),
    ("R singular", lambda: estimator(filter_settings=settings(R=np.zeros((13, 13)))), ValueError, "R"),
    ("R wrong size", lambda: estimator(filter_settings=settings(R=np.eye(3))), ValueError, "R"),
    ("Q indefinite", lambda: estimator(filter_settings=settings(Q_=-np.eye(24))), ValueError, "Q"),
    ("floor negative", lambda: estimator(filter_settings=settings(floor=-1.0)), ValueError, "floor"),
    (
        "relative floor of 1",
        lambda: estimator(filter_settings=replace(settings(), relative_floor=1.0)),
        ValueError,
        "relative_floor",
    ),
    *[
        (
            f"relative floor {value!r}",
            lambda value=value: estimator(filter_settings=replace(settings(), relative_floor=value)),
            ValueError,
            "relative_floor",
        )
        for value in (-0.1, float("nan"), "0.1")
    ],
    (
        "relative floor a bool",
        lambda: estimator(filter_settings=replace(settings(), relative_floor=True)),
        ValueError,
        "relative_floor",
    ),
    ("filter settings type", lambda: estimator(filter_settings={"P0": 1e-7}), TypeError, "filter_settings"),
    # estimator
    ("estimator model type", lambda: estimator(model="quadrotor"), TypeError, "model"),
    ("estimator dt", lambda: estimator(dt=-0.15), ValueError, "dt"),
    ("estimator horizon", lambda: estimator(horizon=1), ValueError, "horizon"),
    ("estimator memory", lambda: estimator(memory=0), ValueError, "memory"),
    ("estimator memory float", lambda: estimator(memory=2.5), ValueError, "memory"),
    (
        "estimator convention",
        lambda: estimator(residual_convention="mixed"),
        ValueError,
        "residual_convention",
    ),
    ("estimator theta size", lambda: estimator(initial_theta=np.zeros(13)), ValueError, "initial_theta"),
    (
        "estimator theta inf",
        lambda: estimator(initial_theta=np.full(24, np.inf)),
        ValueError,
        "initial_theta",
    ),
    ("estimator gate", lambda: estimator(innovation_gate=-1.0), ValueError, "innovation_gate"),
    ("estimator measurement", lambda: estimator(measurement=[0, 20]), ValueError, "measurement"),
    ("observation size", lambda: estimator().update(np.zeros(3)), ValueError, "observation"),
    # LeafSystems and diagrams
    ("leaf estimator dt", lambda: leaf_estimator(dt=0.0), ValueError, "dt"),
    ("leaf estimator measurement", lambda: leaf_estimator(measurement="attitude"), ValueError, "measurement"),
    ("noise kind", lambda: ObservationNoise(13, 0.15, "cauchy", 0.1, 0), ValueError, "kind"),
    ("noise level", lambda: ObservationNoise(13, 0.15, "normal", -0.1, 0), ValueError, "level"),
    ("noise seed", lambda: ObservationNoise(13, 0.15, "normal", 0.1, -3), ValueError, "seed"),
    ("noise size", lambda: ObservationNoise(0, 0.15, "normal", 0.1, 0), ValueError, "size"),
    ("noise first step", lambda: ObservationNoise(13, 0.15, "normal", 0.1, 0, -1), ValueError, "first_step"),
    ("agent dt", lambda: GoalSwitchingAgent(Q, 0.0, 100, THETA, [(0, GOAL)]), ValueError, "dt"),
    ("agent horizon", lambda: GoalSwitchingAgent(Q, 0.15, 0, THETA, [(0, GOAL)]), ValueError, "horizon"),
    (
        "agent theta",
        lambda: GoalSwitchingAgent(Q, 0.15, 100, THETA[:3], [(0, GOAL)]),
        ValueError,
        "true_theta",
    ),
    (
        "agent schedule",
        lambda: GoalSwitchingAgent(Q, 0.15, 100, THETA, [(5, GOAL)]),
        ValueError,
        "goal_schedule",
    ),
    ("plant dt", lambda: ModelPlant(Q, 0.0, np.zeros(13)), ValueError, "dt"),
    ("plant state size", lambda: ModelPlant(Q, 0.15, np.zeros(3)), ValueError, "initial_state"),
    ("quadrotor plant NaN", lambda: ModelPlant(Q, 0.15, np.full(13, np.nan)), ValueError, "initial_state"),
    ("plant parameters size", lambda: ModelPlant(Q, 0.15, None, np.ones(2)), ValueError, "dynamics block"),
    ("port size mismatch", connect_full_state_to_position_estimator, RuntimeError, "observation"),
    # found by a review as a user: wrong shapes, sizes and types that were accepted or unnamed
    ("goal position size", lambda: Q.goal_from_position([7.0]), ValueError, "position"),
    ("goal size", lambda: Q.theta_with_goal(THETA, [5.0]), ValueError, "goal"),
    ("goal NaN", lambda: Q.theta_with_goal(THETA, np.full(13, np.nan)), ValueError, "goal"),
    ("theta shape", lambda: estimator(initial_theta=np.zeros((4, 6))), ValueError, "initial_theta"),
    ("observation shape", lambda: estimator().update(np.zeros((13, 1))), ValueError, "observation"),
    ("observation text", lambda: estimator().update("abc"), ValueError, "observation"),
    (
        "solver options of the estimator",
        lambda: estimator(solver_options="fast"),
        TypeError,
        "solver_options",
    ),
    ("from_noise sigma size", lambda: FilterSettings.from_noise(Q, [0.1] * 3), ValueError, "sigma"),
    ("from_noise sigma text", lambda: FilterSettings.from_noise(Q, "0.1"), ValueError, "sigma"),
    ("from_scalars P0", lambda: FilterSettings.from_scalars(Q, P0=-1.0), ValueError, "P0"),
    ("from_scalars R zero", lambda: FilterSettings.from_scalars(Q, R=0.0), ValueError, "R"),
    ("from_scalars R text", lambda: FilterSettings.from_scalars(Q, R="a"), ValueError, "R"),
    (
        "from_scalars size",
        lambda: FilterSettings.from_scalars(Q, measurement_size=2.5),
        ValueError,
        "measurement_size",
    ),
    ("from_scalars model", lambda: FilterSettings.from_scalars("quadrotor"), TypeError, "model"),
    (
        "R of another measurement",
        lambda: estimator(filter_settings=FilterSettings.from_noise(Q, 0.1, measurement="position")),
        ValueError,
        "measured entry",
    ),
    (
        "agent horizon bool",
        lambda: GoalSwitchingAgent(Q, 0.15, True, THETA, [(0, GOAL)]),
        ValueError,
        "horizon",
    ),
    (
        "agent switch after the horizon",
        lambda: GoalSwitchingAgent(Q, 0.15, 20, THETA, [(0, GOAL), (50, GOAL)]),
        ValueError,
        "goal_schedule",
    ),
    (
        "agent schedule entry",
        lambda: GoalSwitchingAgent(Q, 0.15, 20, THETA, [(0,)]),
        ValueError,
        "goal_schedule[0]",
    ),
    (
        "agent schedule number",
        lambda: GoalSwitchingAgent(Q, 0.15, 20, THETA, [1, 2]),
        ValueError,
        "goal_schedule[0]",
    ),
    ("noise dt bool", lambda: ObservationNoise(13, True, "normal", 0.1, 0), ValueError, "dt"),
    ("plant state NaN", lambda: _set_plant_state(np.full(13, np.nan)), ValueError, "x"),
    (
        "plant parameters NaN",
        lambda: _set_plant_parameters(np.full(6, np.nan)),
        ValueError,
        "p",
    ),
]


@pytest.mark.parametrize(
    "call, error, field", [case[1:] for case in BAD_INPUTS], ids=[c[0] for c in BAD_INPUTS]
)
def test_bad_input_raises_an_error_naming_the_argument(call, error, field):
    with pytest.raises(error) as raised:
        call()
    assert field in str(raised.value), str(raised.value)


def test_the_table_covers_at_least_25_cases():
    assert len(BAD_INPUTS) >= 25


CLI_CASES = [
    (["simulate", "no-such-scenario"], "no-such-scenario"),
    (["simulate", "r2", "--memory", "0"], "--memory"),
    (["simulate", "r2", "--memory", "ten"], "--memory"),
    (["simulate", "r2", "--residual-convention", "late"], "--residual-convention"),
    (["simulate", "r2", "--seed", "x"], "--seed"),
    (["simulate", "r2", "--seed", str(2**60)], "--seed"),
    (["simulate", "r2", "--out", "/proc/no-such-folder/out"], "--out"),
    (["simulate", "r2", "--meshcat-html", "/proc/no-such-folder/run.html"], "--meshcat-html"),
    (["bench", "--memory-soak", "-1"], "--memory-soak"),
    (["frobnicate"], "frobnicate"),
]


@pytest.mark.parametrize("argv, field", CLI_CASES, ids=[" ".join(a) for a, _ in CLI_CASES])
def test_cli_bad_input_is_one_line_and_a_nonzero_exit(argv, field, capsys):
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse usage errors
        code = exit_.code
    assert code != 0
    error = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(error)
    assert field in error[-1], error


def test_numpy_scalars_are_accepted_where_python_numbers_are():
    """np.float32 / np.int64 arguments (e.g. read from an array) work like Python numbers, and
    one noise level may be given as a list of one."""
    one = FilterSettings.from_noise(Q, [0.1]).measurement_covariance
    np.testing.assert_array_equal(one, FilterSettings.from_noise(Q, 0.1).measurement_covariance)
    FilterSettings.from_noise(Q, np.float32(0.1))
    plant = ModelPlant(Q, np.float32(0.15))
    assert plant.dt == pytest.approx(0.15)
    noise = ObservationNoise(np.int64(13), 0.15, "normal", np.float64(0.1), 0)
    assert noise.size == 13 and noise.get_input_port(0).size() == 13
    floored = replace(settings(), floor=np.float32(1e-8))
    estimator(filter_settings=floored)


def _straight_walk(path, samples: int):
    """A recording of ``samples`` samples at 10 Hz walking along x at 1 m/s."""
    from oip_drake.recordings import write_recording

    times = 0.1 * np.arange(samples)
    positions = np.column_stack([times, np.zeros(samples), np.zeros(samples)])
    return write_recording(path, times, positions, np.zeros((samples, 3)))


def test_replay_options_are_checked_before_the_run(tmp_path, capsys, monkeypatch):
    """A horizon too large for memory (it had exhausted the machine's memory) and magnitudes a
    scenario file refuses are one error line naming the option, before anything runs; a
    refused replay leaves no output folder (its default one under out/ included)."""
    csv = _straight_walk(tmp_path / "walk.csv", 20)
    monkeypatch.chdir(tmp_path)
    cases = [
        (["--horizon", str(10**9)], "--horizon: 1000000000 steps would need about"),
        (["--initial-goal", "1e300,1"], "--initial-goal: expected magnitudes <= 1e+06"),
        (["--true-goal", "1e300,1"], "--true-goal: expected magnitudes <= 1e+06"),
        (["--P0", "1e300"], "--P0: expected a magnitude <= 1e+06"),
        (["--R", "1e300"], "--R: expected a magnitude <= 1e+06"),
        (["--P0-goal=-1"], "--P0-goal: expected a number >= 0"),
        (["--dt", "3"], "--dt: expected a number in [0.001, 1] s"),
        (["--out", "/proc/no-such-folder/out"], "--out: cannot write into"),
    ]
    for options, message in cases:
        argv = ["replay", str(csv), "--model", "ground-robot", "--no-plots", *options]
        assert main(argv) == 2, options
        error = capsys.readouterr().err.strip().splitlines()
        assert error[-1].startswith(f"oip-drake replay: error: {message}"), error
    assert not (tmp_path / "out").exists()
    missing = ["replay", str(tmp_path / "missing.csv"), "--model", "ground-robot", "--out", "new/folder"]
    assert main(missing) == 2
    assert "missing.csv" in capsys.readouterr().err
    assert not (tmp_path / "new").exists()


def test_replay_checks_the_horizon_it_takes_from_the_data_against_memory(tmp_path, monkeypatch):
    """Without --horizon the horizon is the data's length, e.g. a long log resampled at a small
    dt: it gets the same memory check (here with 200 kB free)."""
    from oip_drake import scenarios
    from oip_drake.replay import ReplaySettings, replay

    csv = _straight_walk(tmp_path / "walk.csv", 30)
    monkeypatch.setattr(scenarios, "available_memory_bytes", lambda: 200_000)
    for horizon in (29, None):
        with pytest.raises(ValueError, match=r"^horizon: 29 steps would need about"):
            replay(csv, "ground-robot", ReplaySettings(horizon=horizon))
