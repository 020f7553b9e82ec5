"""One diagram, many contexts: the scenario reaches the plant, contexts re-simulate bit for bit."""

import inspect

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from oip_drake.diagrams import (
    STRUCTURE_FIELDS,
    build_intention_prediction_diagram,
    logged,
    run_to_end,
    simulate,
    structure_key,
)
from oip_drake.estimator import ShiftingHorizonEstimator
from oip_drake.scenarios import reference_scenario
from oip_drake.systems import STATUS_CODES, IntentionEstimator
from oip_drake.systems.estimator import STATUS_WAITING
from oip_drake.systems.plant import get_plant_parameters

SHORT = reference_scenario("r2").with_overrides(
    name="short", horizon=12, goal_schedule=[(0, (2.0, 10.0, 1.0)), (6, (10.0, 5.0, 1.0))]
)


def test_every_dynamics_parameter_of_true_theta_reaches_the_plant():
    model = SHORT.model_instance()
    true_theta = model.default_theta()
    dynamics = model.parameter_layout.slices["dynamics"]
    true_theta[dynamics] = [1.1, 1.2, 1.3, 1.4, 0.5, 0.02]
    scenario = SHORT.with_overrides(true_theta=tuple(true_theta))
    handles = build_intention_prediction_diagram(scenario)
    for context in (handles.diagram.CreateDefaultContext(), handles.create_context()):
        p = get_plant_parameters(model, handles.plant, handles.plant.GetMyContextFromRoot(context))
        np.testing.assert_array_equal(p, true_theta[dynamics])
    # A context made for another scenario of the same structure gets that scenario's dynamics.
    other = scenario.with_overrides(true_theta=None)
    context = handles.create_context(scenario=other)
    p = get_plant_parameters(model, handles.plant, handles.plant.GetMyContextFromRoot(context))
    np.testing.assert_array_equal(p, model.default_theta()[dynamics])


def test_the_plant_flies_the_agents_mass():
    """The issue's case: with mass 1.3 in true_theta the agent still reaches its goal."""
    model = SHORT.model_instance()
    theta = model.default_theta()
    theta[3] = 1.3
    scenario = SHORT.with_overrides(
        horizon=30, goal_schedule=[(0, (2.0, 10.0, 1.0))], true_theta=tuple(theta)
    )
    results = simulate(scenario)
    final = results.true_state[-1, :3]
    assert np.linalg.norm(final - (2.0, 10.0, 1.0)) < 1.0


def test_resimulating_a_context_is_bit_identical():
    handles = build_intention_prediction_diagram(SHORT)
    steps = SHORT.horizon
    context = handles.create_context()
    start = context.Clone()
    first = run_to_end(handles, steps, context)
    again = run_to_end(handles, steps, start)
    for name in ("true_state", "goal_estimate", "parameter_estimate", "parameter_covariance", "status"):
        np.testing.assert_array_equal(
            logged(handles, first, name, steps), logged(handles, again, name, steps), err_msg=name
        )
    estimator = handles.estimator
    a = estimator.get_memory(estimator.GetMyContextFromRoot(first))
    b = estimator.get_memory(estimator.GetMyContextFromRoot(again))
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.state.covariance, b.state.covariance)
    # The timings went to the profile, one record per update.
    assert sorted(estimator.profile.records) == list(range(steps))


def test_a_context_cloned_mid_run_continues_bit_identically():
    """Cloned in the middle of the start-state hypotheses' comparison (noise-study trial 58 at
    normal 0.5, full horizon) and continued in a new Simulator, the clone ends where the
    uninterrupted run does (the agent's initialization event keeps the plan of the clone's
    step)."""
    from oip_drake.experiments.base import TrialSpec
    from oip_drake.experiments.registry import get_experiment

    scenario = (
        get_experiment("noise")
        .scenario(TrialSpec("noise", "normal-0.5/ocil", 58, 0))
        .with_overrides(horizon=16)
    )
    handles = build_intention_prediction_diagram(scenario)
    estimator, dt = handles.estimator, scenario.dt

    def memory(context):
        return estimator.get_memory(estimator.GetMyContextFromRoot(context))

    reference = handles.create_context()
    simulator = Simulator(handles.diagram, reference)
    simulator.Initialize()
    simulator.AdvanceTo(14.25 * dt)
    context = handles.create_context()
    simulator = Simulator(handles.diagram, context)
    simulator.Initialize()
    simulator.AdvanceTo(3.25 * dt)
    assert memory(context).state.rivals, "the clone is taken while hypotheses are compared"
    clone = context.Clone()
    simulator.AdvanceTo(14.25 * dt)
    resumed = Simulator(handles.diagram, clone)
    resumed.Initialize()
    resumed.AdvanceTo(14.25 * dt)
    for run in (context, clone):
        np.testing.assert_array_equal(memory(run).state.theta, memory(reference).state.theta)
        np.testing.assert_array_equal(memory(run).state.observations, memory(reference).state.observations)
        np.testing.assert_array_equal(memory(run).status, memory(reference).status)


def _logged_run(handles, context, steps) -> dict:
    names = ("true_state", "true_goal", "observation", "goal_estimate", "parameter_covariance", "status")
    return {name: logged(handles, context, name, steps) for name in names}


def test_initializing_again_mid_run_or_a_forced_publish_changes_nothing():
    """A Simulator initialized again mid-run (as after editing a Context) keeps the agent's plan
    (it used to plan again from step 0 and run behind its schedule), and a ForcedPublish between
    two AdvanceTo calls (a visualizer's refresh) adds a logger sample off the sampling grid that
    the logs leave out (it used to overwrite the row of its step)."""
    handles = build_intention_prediction_diagram(SHORT)
    steps, dt = SHORT.horizon, SHORT.dt
    reference = _logged_run(handles, run_to_end(handles, steps, handles.create_context()), steps)
    for interruption in ("initialize", "publish"):
        context = handles.create_context()
        simulator = Simulator(handles.diagram, context)
        simulator.Initialize()
        simulator.AdvanceTo(3.3 * dt)
        if interruption == "initialize":
            simulator.Initialize()
        else:
            handles.diagram.ForcedPublish(context)
        simulator.AdvanceTo(steps * dt)
        interrupted = _logged_run(handles, context, steps)
        for name, values in reference.items():
            np.testing.assert_array_equal(interrupted[name], values, err_msg=f"{interruption}: {name}")
    # The goal switch at step 6 is in the logged truth after the re-initialization as well.
    assert reference["true_goal"][5, 0] == 2.0 and reference["true_goal"][6, 0] == 10.0


def test_initializing_again_after_an_edit_or_just_after_an_event_plans_right():
    """An edit of the goal schedule between two initializations (at t = 0 or mid-run) is
    followed (the plan was kept: the agent flew the old goal); a time one rounding error after
    a re-planning event counts that event (the agent planned again a step behind)."""
    handles = build_intention_prediction_diagram(SHORT)
    steps, dt, agent = SHORT.horizon, SHORT.dt, handles.agent
    edited = [(0, (-5.0, -5.0, 3.0)), (6, (10.0, 5.0, 1.0))]
    reference = handles.create_context()
    agent.set_goal_schedule(agent.GetMyMutableContextFromRoot(reference), edited)
    expected = logged(handles, run_to_end(handles, steps, reference), "true_state", steps)
    context = handles.create_context()
    simulator = Simulator(handles.diagram, context)
    simulator.Initialize()
    agent.set_goal_schedule(agent.GetMyMutableContextFromRoot(context), edited)
    simulator.Initialize()
    simulator.AdvanceTo(steps * dt)
    np.testing.assert_array_equal(logged(handles, context, "true_state", steps), expected)
    # Mid-run: the edit takes effect from the re-initialization on (a new plan to the goal then
    # in force), so the path leaves the unedited one there.
    unedited = _logged_run(handles, run_to_end(handles, steps, handles.create_context()), steps)
    context = handles.create_context()
    simulator = Simulator(handles.diagram, context)
    simulator.Initialize()
    simulator.AdvanceTo(3.3 * dt)
    agent.set_goal_schedule(agent.GetMyMutableContextFromRoot(context), edited)
    simulator.Initialize()
    simulator.AdvanceTo(steps * dt)
    path = logged(handles, context, "true_state", steps)
    np.testing.assert_array_equal(path[:4], unedited["true_state"][:4])
    assert np.abs(path[6:] - unedited["true_state"][6:]).max() > 1e-3
    assert agent.get_plan(agent.GetMyContextFromRoot(context)).goal[0] == 10.0  # the switch at 6
    for k in (2, 3, 6):  # (k + 1/2) dt is one rounding error after Drake's event time for k = 3, 6
        context = handles.create_context()
        simulator = Simulator(handles.diagram, context)
        simulator.Initialize()
        simulator.AdvanceTo((k + 0.5) * dt)
        simulator.Initialize()
        simulator.AdvanceTo(steps * dt)
        np.testing.assert_array_equal(logged(handles, context, "true_state", steps), unedited["true_state"])


def test_the_agents_outputs_before_initialization_are_the_contexts():
    handles = build_intention_prediction_diagram(SHORT)
    model, agent = SHORT.model_instance(), handles.agent
    context = agent.CreateDefaultContext()
    theta = model.default_theta()
    theta[3] *= 2.0  # the mass, hence the hover thrust
    agent.set_true_theta(context, theta)
    agent.set_goal_schedule(context, [(0, (7.0, 7.0, 7.0)), (6, (1.0, 2.0, 3.0))])
    goal = agent.GetOutputPort("current_goal").Eval(context)
    np.testing.assert_array_equal(goal[:3], (7.0, 7.0, 7.0))
    thrusts = agent.GetOutputPort(model.input_port_name).Eval(context)
    np.testing.assert_array_equal(thrusts, model.nominal_input(theta))
    assert thrusts[0] == 2.0 * model.nominal_input(model.default_theta())[0]


def test_initial_guess_is_a_context_parameter():
    handles = build_intention_prediction_diagram(SHORT)
    model = handles.model
    estimator = handles.estimator
    guess = SHORT.initial_theta(model)
    guess[model.parameter_layout.goal_slice][:3] = (1.0, 2.0, 3.0)
    context = handles.create_context(scenario=SHORT.with_overrides(initial_guess={"theta": list(guess)}))
    estimator_context = estimator.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(
        estimator.GetOutputPort("goal_estimate").Eval(estimator_context)[:3], (1, 2, 3)
    )
    default = handles.create_context()
    np.testing.assert_array_equal(
        estimator.GetOutputPort("goal_estimate").Eval(estimator.GetMyContextFromRoot(default))[:3], (0, 0, 0)
    )
    with pytest.raises(ValueError, match="P0"):
        estimator.set_initial_covariance(estimator.GetMyMutableContextFromRoot(context), -np.eye(24))


def test_a_scenario_of_another_structure_is_refused():
    handles = build_intention_prediction_diagram(SHORT)
    with pytest.raises(ValueError, match=r"structure differs .*\(memory 5 against 10\); build a diagram"):
        handles.create_context(scenario=SHORT.with_overrides(memory=5))
    with pytest.raises(
        ValueError, match=r"\(dt 0.1 against 0.15; start_state 'observed' against 'estimated'\)"
    ):
        handles.create_context(scenario=SHORT.with_overrides(dt=0.1, start_state="observed"))
    # The names of the key's entries stay in step with the key.
    assert len(STRUCTURE_FIELDS) == len(structure_key(SHORT))


def test_every_filter_entry_the_context_does_not_set_is_in_the_structure_key():
    """A built diagram's estimator keeps its filter settings; only theta_0 and P0 are set per
    Context. Any other filter entry must be in the structure key, or a study's cached diagram
    would run one setting's trials with another's filter (as filter.Q_goal_position once did)."""
    from oip_drake.scenarios import FilterSpec

    set_per_context = {"P0", "P0_goal_position"}
    keyed = {name.removeprefix("filter.") for name in STRUCTURE_FIELDS if name.startswith("filter.")}
    assert set(FilterSpec.KEYS) - set_per_context == keyed | {"relative_floor"}
    assert "relative floor" in STRUCTURE_FIELDS  # relative_floor, resolved for the convention
    walking = SHORT.with_overrides(filter={**SHORT.filter.to_dict(), "Q_goal_position": 1e-4})
    assert structure_key(walking) != structure_key(SHORT)


def test_status_codes_cover_the_status_before_the_first_observation():
    handles = build_intention_prediction_diagram(SHORT)
    context = handles.create_context()
    estimator = handles.estimator
    status = estimator.GetOutputPort("status").Eval(estimator.GetMyContextFromRoot(context))
    assert status[0] == STATUS_CODES[STATUS_WAITING] == -1
    simulator = Simulator(handles.diagram, context)
    simulator.AdvanceTo(0.5 * SHORT.dt)
    status = estimator.GetOutputPort("status").Eval(estimator.GetMyContextFromRoot(context))
    assert status[0] == STATUS_CODES["initial"]
    assert len(set(STATUS_CODES.values())) == len(STATUS_CODES)


def test_both_estimators_take_the_same_keyword_only_arguments():
    core = list(inspect.signature(ShiftingHorizonEstimator).parameters.values())
    leaf = list(inspect.signature(IntentionEstimator).parameters.values())
    assert [p.name for p in core] == [p.name for p in leaf]
    assert [p.name for p in core[:6]] == [
        "model",
        "dt",
        "horizon",
        "memory",
        "initial_theta",
        "filter_settings",
    ]
    assert all(p.kind == inspect.Parameter.KEYWORD_ONLY for p in core[1:] + leaf[1:])
    with pytest.raises(TypeError):
        ShiftingHorizonEstimator(SHORT.model_instance(), 0.15, 100, 10)


def test_set_random_context_returns_every_parameter_to_the_built_scenarios():
    """What drake-systems.md says of SetRandomContext (and so of RandomSimulation)."""
    from pydrake.common import RandomGenerator

    noisy = SHORT.with_overrides(noise={"kind": "normal", "sigma": 0.05, "seed": 3})
    handles = build_intention_prediction_diagram(noisy)
    other = noisy.with_overrides(goal_schedule=[(0, (1.0, 1.0, 1.0)), (6, (3.0, 3.0, 1.0))])
    context = handles.create_context(seed=5, scenario=other)
    agent_context = handles.agent.GetMyContextFromRoot(context)
    assert handles.noise.get_seed(handles.noise.GetMyContextFromRoot(context)) == 5
    np.testing.assert_array_equal(handles.agent.get_goal_schedule(agent_context)[0][1][:3], (1, 1, 1))
    handles.diagram.SetRandomContext(context, RandomGenerator(7))
    assert handles.noise.get_seed(handles.noise.GetMyContextFromRoot(context)) == 3
    agent_context = handles.agent.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(handles.agent.get_goal_schedule(agent_context)[0][1][:3], (2, 10, 1))


def test_random_simulation_varies_the_noise_when_make_simulator_builds_with_a_drawn_seed():
    """The recipe of drake-systems.md for Drake's RandomSimulation: SetRandomContext returns the
    noise seed to the built diagram's, so make_simulator builds the diagram with a seed drawn
    from the generator. Different generators give different noise, the same one the same run."""
    from pydrake.common import RandomGenerator
    from pydrake.systems.analysis import RandomSimulation

    noisy = SHORT.with_overrides(noise={"kind": "normal", "sigma": 0.05, "seed": 0})

    def make_simulator(generator):
        seeded = noisy.with_overrides(noise={**noisy.noise.to_dict(), "seed": generator()})
        return Simulator(build_intention_prediction_diagram(seeded).diagram)

    def output(system, context):
        estimator = system.GetSubsystemByName("intention_estimator")
        return estimator.GetOutputPort("goal_estimate").Eval(estimator.GetMyContextFromRoot(context))[0]

    final_time = SHORT.horizon * SHORT.dt
    runs = [RandomSimulation(make_simulator, output, final_time, RandomGenerator(seed)) for seed in (1, 2, 1)]
    assert runs[0] != runs[1] and runs[0] == runs[2]


def test_a_studys_cached_diagram_carries_the_filter_of_its_own_setting():
    """Two scenarios that differ only in a filter entry get two diagrams in a study's worker,
    each estimator with its own settings (the walk of the goal once shared the plain one's)."""
    from oip_drake.experiments.runner import trial_diagram

    walking = SHORT.with_overrides(filter={**SHORT.filter.to_dict(), "Q_goal_position": 1e-3})
    plain_handles, walking_handles = trial_diagram(SHORT), trial_diagram(walking)
    assert plain_handles is not walking_handles and trial_diagram(SHORT) is plain_handles
    default_walk = plain_handles.estimator.estimator.process_covariance  # the default, 1e-4
    walk = walking_handles.estimator.estimator.process_covariance
    np.testing.assert_array_equal(walk, walking.filter_settings().process_covariance)
    np.testing.assert_array_equal(walk, 10 * default_walk)
