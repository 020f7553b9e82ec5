"""The Drake systems and diagrams: equivalence with the core, scalar conversion, contexts, seeds."""

import json

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from oip_drake.agent import simulate_agent
from oip_drake.diagrams import build_intention_prediction_diagram, logged, run_to_end, simulate
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
from oip_drake.models import get_model
from oip_drake.scenarios import reference_scenario
from oip_drake.systems import GoalSwitchingAgent, IntentionEstimator, ModelPlant

SHORT = reference_scenario("r2").with_overrides(
    name="short", horizon=40, goal_schedule=[(0, (2.0, 10.0, 1.0)), (15, (10.0, 5.0, 1.0))], memory=10
)


@pytest.mark.parametrize("convention", ["paper", "reference-code"])
def test_diagram_equals_estimator_driven_by_hand(convention):
    scenario = reference_scenario("r2").with_overrides(residual_convention=convention)
    results = simulate(scenario)
    model = scenario.model_instance()
    estimator = ShiftingHorizonEstimator(
        model, dt=scenario.dt, horizon=scenario.horizon, memory=scenario.memory,
        initial_theta=scenario.initial_theta(model), filter_settings=scenario.filter_settings(model),
        residual_convention=convention,
    )  # fmt: skip
    reports = [estimator.update(y) for y in results.observation]
    np.testing.assert_allclose(results.theta, [report.theta for report in reports], rtol=0, atol=1e-9)
    # Every estimator output is logged at the step of its update, the state estimate too.
    assert reports[0].state_estimate is None and not results.state_estimate[0].any()
    for k, report in enumerate(reports[1:], start=1):
        np.testing.assert_allclose(results.state_estimate[k], report.state_estimate, rtol=0, atol=1e-9)
        np.testing.assert_allclose(
            results.state_variance[k], np.diag(report.state_covariance), rtol=0, atol=1e-12
        )
    # The plant and agent reproduce the framework-free agent.
    states, _ = simulate_agent(
        model, scenario.dt, 100, model.default_theta(), scenario.goal_schedule_full(model)
    )
    np.testing.assert_allclose(results.true_state, states[:100], atol=1e-9)
    if convention == "reference-code":
        assert abs(results.goal_error[99] - 0.101) / 0.101 < 0.01


def test_plant_autodiff_jacobian_matches_finite_differences():
    plant = ModelPlant(get_model("quadrotor"), 0.15)
    plant_ad = plant.ToAutoDiffXd()
    assert plant.ToSymbolic() is not None
    rng = np.random.default_rng(3)
    x = plant.initial_state + 0.1 * rng.normal(size=13)
    u = 2.5 + 0.3 * rng.normal(size=4)

    def step(system, context, xv, uv):
        system.set_state(context, xv)
        system.get_input_port(0).FixValue(context, uv)
        return system.EvalUniquePeriodicDiscreteUpdate(context).get_vector().CopyToVector()

    context_ad = plant_ad.CreateDefaultContext()
    z = InitializeAutoDiff(np.concatenate([x, u])).reshape(-1)
    jacobian = ExtractGradient(np.asarray(step(plant_ad, context_ad, z[:13], z[13:])).reshape(-1))
    context = plant.CreateDefaultContext()
    h = 1e-6
    fd = np.empty((13, 17))
    for j in range(17):
        e = np.zeros(17)
        e[j] = h
        plus = step(plant, context, x + e[:13], u + e[13:]).copy()
        minus = step(plant, context, x - e[:13], u - e[13:]).copy()
        fd[:, j] = (plus - minus) / (2 * h)
    np.testing.assert_allclose(jacobian, fd, atol=1e-7)


def test_mass_parameter_is_per_context():
    handles = build_intention_prediction_diagram(SHORT)
    heavy, light = handles.create_context(), handles.create_context()
    p = handles.plant.get_dynamics_parameters(handles.plant.GetMyContextFromRoot(heavy))
    p[3] = 1.3
    handles.plant.set_dynamics_parameters(handles.plant.GetMyMutableContextFromRoot(heavy), p)
    assert handles.plant.get_dynamics_parameters(handles.plant.GetMyContextFromRoot(light))[3] == 1.0
    steps = SHORT.horizon
    heavy, light = run_to_end(handles, steps, heavy), run_to_end(handles, steps, light)
    x_heavy = logged(handles, heavy, "true_state", steps)
    x_light = logged(handles, light, "true_state", steps)
    assert np.abs(x_heavy[-1] - x_light[-1]).max() > 1e-2
    fresh = run_to_end(handles, steps)
    np.testing.assert_array_equal(logged(handles, fresh, "true_state", steps), x_light)


def test_contexts_and_clones_evolve_independently_and_identically():
    handles = build_intention_prediction_diagram(SHORT)
    first = handles.create_context()
    simulator = Simulator(handles.diagram, first)
    simulator.Initialize()
    simulator.AdvanceTo(4 * SHORT.dt + 0.01)
    clone = first.Clone()
    second = handles.create_context()
    estimator = handles.estimator
    before = estimator.get_memory(estimator.GetMyContextFromRoot(first)).state.theta.copy()
    run_to_end(handles, SHORT.horizon, second)
    # Running another context did not touch the first one.
    np.testing.assert_array_equal(
        estimator.get_memory(estimator.GetMyContextFromRoot(first)).state.theta, before
    )
    simulator.AdvanceTo(SHORT.horizon * SHORT.dt)
    simulator = Simulator(handles.diagram, clone)
    simulator.Initialize(InitializeParams(suppress_initialization_events=True))
    simulator.AdvanceTo(SHORT.horizon * SHORT.dt)
    thetas = [
        estimator.get_memory(estimator.GetMyContextFromRoot(c)).state.theta for c in (first, clone, second)
    ]
    np.testing.assert_array_equal(thetas[0], thetas[1])
    np.testing.assert_array_equal(thetas[0], thetas[2])


def test_same_seed_same_results_different_seed_different_noise():
    noisy = SHORT.with_overrides(noise={"kind": "normal", "sigma": 0.01, "seed": 7})
    a, b, c = simulate(noisy), simulate(noisy), simulate(noisy, seed=8)
    assert c.to_json_dict()["scenario"]["noise"]["seed"] == 8  # the seed in use is recorded
    assert a.to_json_dict()["scenario"]["noise"]["seed"] == 7
    for bad in (2.7, "3", True):  # checked as a scenario's seed, not rounded
        with pytest.raises(ValueError, match=r"noise\.seed: expected an integer"):
            simulate(noisy, seed=bad)
    np.testing.assert_array_equal(a.observation, b.observation)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_array_equal(a.status, b.status)
    assert np.abs(a.observation - c.observation).min() > 0
    assert np.abs(a.observation - a.true_state).max() > 1e-3
    uniform = SHORT.with_overrides(noise={"kind": "uniform", "sigma": 0.05, "seed": 1})
    noise = simulate(uniform).observation - a.true_state
    assert np.abs(noise).max() <= 0.05 and np.abs(noise).max() > 0.03


def test_estimator_in_a_user_built_point_mass_diagram():
    model = get_model("point-mass")
    dt, horizon = 0.1, 30
    true_theta = model.default_theta()
    builder = DiagramBuilder()
    plant = builder.AddSystem(ModelPlant(model, dt))
    agent = builder.AddSystem(GoalSwitchingAgent(model, dt, horizon, true_theta, [(0, (3.0, -2.0))]))
    guess = true_theta.copy()
    guess[model.parameter_layout.goal_slice] = (0.0, 0.0, 0.0, 0.0)
    settings = FilterSettings.from_scalars(model, P0=1e-6, P0_goal_position=10.0, R=1e-6)
    estimator = builder.AddSystem(
        IntentionEstimator(
            model, dt=dt, horizon=horizon, memory=8, initial_theta=guess, filter_settings=settings
        )
    )
    builder.Connect(agent.GetOutputPort("force"), plant.GetInputPort("force"))
    builder.Connect(plant.GetOutputPort("state"), agent.GetInputPort("state"))
    builder.Connect(plant.GetOutputPort("state"), estimator.GetInputPort("observation"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    simulator.AdvanceTo(horizon * dt)
    memory = estimator.get_memory(estimator.GetMyContextFromRoot(simulator.get_context()))
    goal = memory.state.theta[model.parameter_layout.goal_slice]
    assert np.linalg.norm(goal[:2] - (3.0, -2.0)) < 0.05 * np.hypot(3.0, 2.0)


def _r2_estimator_settings(quadrotor) -> dict:
    """The estimator arguments of the reference scenario R2 (T = 100, T_m = 10)."""
    scenario = reference_scenario("r2")
    return dict(
        dt=scenario.dt, horizon=100, memory=10, initial_theta=scenario.initial_theta(quadrotor),
        filter_settings=scenario.filter_settings(quadrotor),
    )  # fmt: skip


def test_estimator_fed_by_a_trajectory_source(quadrotor, r2_states):
    scenario = reference_scenario("r2")
    steps = 30
    times = scenario.dt * np.arange(steps)
    builder = DiagramBuilder()
    source = builder.AddSystem(
        # Each sample is held from half a period before its time, so the update at k dt reads it
        # (the hold's last segment repeats the last sample).
        TrajectorySource(
            PiecewisePolynomial.ZeroOrderHold(
                np.append(times, steps * scenario.dt) - scenario.dt / 2, r2_states[: steps + 1].T
            )
        )
    )
    settings = _r2_estimator_settings(quadrotor)
    estimator = builder.AddSystem(IntentionEstimator(quadrotor, **settings))
    builder.Connect(source.get_output_port(0), estimator.get_input_port(0))
    status_logger = LogVectorOutput(estimator.GetOutputPort("status"), builder, scenario.dt)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(steps * scenario.dt)
    context = estimator.GetMyContextFromRoot(simulator.get_context())
    by_hand = ShiftingHorizonEstimator(quadrotor, **settings)
    for k in range(steps):
        by_hand.update(r2_states[k])
    np.testing.assert_allclose(estimator.get_memory(context).state.theta, by_hand.state.theta, atol=1e-9)
    predicted = estimator.GetOutputPort("predicted_trajectory").Eval(context)
    assert predicted.shape == (100 - (steps - 1 - 10) + 1, 13)
    codes = status_logger.FindLog(simulator.get_context()).data()[0]
    assert set(codes[2:]) == {1.0}


def test_predicted_trajectory_output_is_a_copy(quadrotor, r2_states):
    """Editing the evaluated output in place (e.g. to shift it for a plot) changes nothing later."""
    from oip_drake.diagrams import build_replay_diagram

    scenario = reference_scenario("r2")
    settings = _r2_estimator_settings(quadrotor)
    steps = 8
    thetas = []
    for edit in (False, True):
        estimator = IntentionEstimator(quadrotor, **settings)
        handles = build_replay_diagram(scenario.dt * np.arange(steps), r2_states[:steps], estimator)
        simulator = Simulator(handles.diagram)
        simulator.Initialize()
        context = estimator.GetMyContextFromRoot(simulator.get_context())
        for k in range(steps):
            simulator.AdvanceTo((k + 0.25) * scenario.dt)
            if edit:
                estimator.GetOutputPort("predicted_trajectory").Eval(context)[:] += 1.0
        thetas.append(estimator.get_memory(context).state.theta)
    np.testing.assert_array_equal(thetas[0], thetas[1])


def test_replay_diagram_refuses_times_off_the_estimators_sample_grid(quadrotor, r2_states):
    from oip_drake.diagrams import build_replay_diagram

    scenario = reference_scenario("r2")
    settings = _r2_estimator_settings(quadrotor)
    times = scenario.dt * np.arange(10)
    build_replay_diagram(times, r2_states[:10], IntentionEstimator(quadrotor, **settings))
    for wrong, message in (
        (times + 5.0, r"sample 0 is at 5 s, not 0 s"),
        (0.1 * np.arange(10), r"sample 1 is at 0\.1 s"),
    ):
        with pytest.raises(ValueError, match=message):
            build_replay_diagram(wrong, r2_states[:10], IntentionEstimator(quadrotor, **settings))


def test_port_names_and_size_mismatch_caught_at_build_time(quadrotor):
    estimator = IntentionEstimator(quadrotor, **_r2_estimator_settings(quadrotor))
    names = [estimator.get_output_port(i).get_name() for i in range(estimator.num_output_ports())]
    assert names == [
        "goal_estimate",
        "parameter_estimate",
        "parameter_covariance",
        "predicted_trajectory",
        "state_estimate",
        "state_covariance",
        "status",
    ]
    builder = DiagramBuilder()
    builder.AddSystem(estimator)
    plant = builder.AddSystem(ModelPlant(get_model("point-mass"), 0.15))
    with pytest.raises(RuntimeError, match="size"):
        builder.Connect(plant.GetOutputPort("state"), estimator.get_input_port(0))


def test_results_json_has_the_documented_keys_and_shapes(tmp_path):
    results = simulate(SHORT)
    path = results.write_json(tmp_path / "results.json")
    data = json.loads(path.read_text())
    steps = SHORT.horizon
    for key in ("steps", "goal_estimate", "true_goal", "goal_error", "goal_position_error", "update_seconds",
                "solver_iterations", "start_hypotheses", "theta", "parameter_variance",
                "status"):  # fmt: skip
        assert len(data[key]) == steps, key
    assert set(data["start_hypotheses"]) == {1}  # no noise: no start-state hypotheses
    assert data["scenario"]["name"] == "short" and data["steps"] == list(range(steps))
    assert len(data["goal_estimate"][0]) == 13 and len(data["theta"][0]) == 24
    assert data["status"][0] == "initial" and set(data["status"][1:]) == {"updated"}
    goal = np.array(data["goal_estimate"])
    true_goal = np.array(data["true_goal"])
    np.testing.assert_allclose(data["goal_error"], np.sum((goal - true_goal) ** 2, axis=1), rtol=1e-12)
    np.testing.assert_allclose(true_goal[15, :3], (10, 5, 1))


def test_observations_before_the_first_noisy_step_are_exact():
    """noise.first_step = 1 (a known initial state): the observation at k = 0 is the true state,
    the later ones carry the same noise as without first_step."""
    scenario = reference_scenario("r2").with_overrides(
        noise={"kind": "normal", "sigma": 0.1, "seed": 3},
        horizon=8,
        goal_schedule=[{"step": 0, "goal": [2.0, 10.0, 1.0]}],
    )
    known = simulate(scenario.with_overrides(noise={**scenario.noise.to_dict(), "first_step": 1}))
    noisy = simulate(scenario)
    np.testing.assert_array_equal(known.observation[0], known.true_state[0])
    assert np.all(noisy.observation[0] != noisy.true_state[0])
    np.testing.assert_array_equal(
        known.observation[1:] - known.true_state[1:], noisy.observation[1:] - noisy.true_state[1:]
    )


def test_updates_floor_against_the_guess_set_in_the_context(quadrotor, r2_states):
    """The relative floor refers to the context's initial theta (a parameter), not to the guess
    the system was built with: a mass guessed 3x too large in the context (built with the true
    mass 1), a wide prior on it and relative_floor 0.5 stop the mass at 1.5, not at 0.5."""
    from conftest import default_guess, wide_mass_prior

    mass = quadrotor.parameter_layout.labels.index("mass")
    built = default_guess(quadrotor)
    system = IntentionEstimator(
        quadrotor, dt=0.15, horizon=100, memory=10, initial_theta=built,
        filter_settings=wide_mass_prior(quadrotor, 0.5),
    )  # fmt: skip
    context = system.CreateDefaultContext()
    guess = built.copy()
    guess[mass] = 3.0
    system.set_initial_theta(context, guess)
    state = system.current_state(context)
    np.testing.assert_array_equal(state.initial_theta, guess)
    masses = []
    for k in range(25):
        state, report = system.estimator.advance(state, r2_states[k])
        masses.append(report.theta[mass])
    assert min(masses) == 1.5


def test_read_status_log_reads_each_column_of_the_status_rows():
    from oip_drake.systems.estimator import STATUS_CODES, STATUS_FIELDS, read_status_log

    rows = np.zeros((4, len(STATUS_FIELDS)))
    column = {name: STATUS_FIELDS.index(name) for name in STATUS_FIELDS}
    rows[:, column["code"]] = [STATUS_CODES["initial"], STATUS_CODES["updated"], 4.0, STATUS_CODES["updated"]]
    rows[:, column["solver_iterations"]] = [0, 2, 40, 1]
    rows[:, column["start_hypotheses"]] = [1, 4, 4, 1]
    rows[:, column["window_start"]] = [0, 0, 0, 1]
    rows[3, column["detection"]] = 1.0
    rows[3, column["detector_statistic"]] = 12.5
    rows[3, column["goal_inflation"]] = 0.25
    rows[:, column["start_drift"]] = [0, 1, 2, 3]
    log = read_status_log(rows)
    assert log.start_drift == ["", "settings", "boosted", "reduced"]
    assert log.names == ["initial", "updated", "skipped-solver-failure", "updated"]
    np.testing.assert_array_equal(log.solver_iterations, [0, 2, 40, 1])
    np.testing.assert_array_equal(log.start_hypotheses, [1, 4, 4, 1])
    np.testing.assert_array_equal(log.memory, [np.nan, 1, np.nan, 2])
    assert log.detections == [{"step": 3, "statistic": 12.5, "inflation": 0.25}]


def test_an_agent_fed_a_non_finite_state_names_itself_and_its_input():
    model = get_model("quadrotor")
    agent = GoalSwitchingAgent(model, 0.15, 10, model.default_theta(), [(0, (2.0, 10.0, 1.0))])
    simulator = Simulator(agent)
    agent.GetInputPort("state").FixValue(simulator.get_mutable_context(), np.full(13, np.nan))
    with pytest.raises(ValueError, match=r"GoalSwitchingAgent: its 'state' input is not finite at step 0"):
        simulator.Initialize()
