"""The start-state drift boost: its detector and its smoothness test on made-up innovations, its
settings, and its effect in the estimator (a goal switch found at once; nothing changes while it
never fires; the reduced drift where the innovations are smooth, not under noise)."""

import dataclasses
import itertools

import numpy as np
import pytest

from oip_drake.diagrams import simulate
from oip_drake.scenarios import FilterSpec, ScenarioError, reference_scenario
from oip_drake.start_boost import BoostState, StartProcessBoost, boosted, observe_innovation, smooth


def _run(boost, innovations):
    state, detections = BoostState(), []
    for step, innovation in enumerate(innovations, start=1):
        state, detected = observe_innovation(boost, state, step, innovation)
        if detected:
            detections.append(step)
    return state, detections


def test_a_jump_of_the_innovations_change_is_detected_and_smooth_growth_is_not():
    boost = StartProcessBoost(threshold=5.0, history=4, steps=3)
    # Innovations that grow steadily (a wrong model): each change is 1, 1.1, 1.2, ...
    smooth = [np.array([0.5 * k + 0.05 * k * (k - 1) / 2, 0.0]) for k in range(12)]
    _, detections = _run(boost, smooth)
    assert detections == []
    # The same with a sudden change of 6 at step 9 (more than 5x the median change, about 1.4).
    jumped = [e + (np.array([0.0, 6.0]) if k >= 8 else 0.0) for k, e in enumerate(smooth)]
    state, detections = _run(boost, jumped)
    assert detections == [9] and state.detections == (9,) and state.detection == 9
    assert len(state.changes) == 4
    # The boost covers the window shifts of the 3 steps after the detection, not its own.
    assert [step for step in range(7, 15) if boosted(boost, state, step)] == [10, 11, 12]
    assert not boosted(boost, BoostState(), 0)


def test_the_detector_needs_half_its_history_and_skips_non_finite_innovations():
    boost = StartProcessBoost(threshold=2.0, history=6)
    # Two changes of 1, then a change of 100: too little history (3 needed) to judge it.
    _, detections = _run(boost, [np.zeros(1), np.ones(1), np.full(1, 2.0), np.full(1, 102.0)])
    assert detections == []
    # Three changes of 1 first: now it is judged, and found.
    innovations = [np.zeros(1), np.ones(1), np.full(1, 2.0), np.full(1, 3.0), np.full(1, 103.0)]
    _, detections = _run(boost, innovations)
    assert detections == [5]
    # A NaN innovation is not observed: the next change is taken from the last finite one.
    state, _ = _run(boost, [np.zeros(1), np.full(1, np.nan), np.ones(1)])
    assert state.changes == (1.0,) and state.sizes == (0.0, 1.0)


def test_smooth_innovations_are_told_from_white_noise():
    boost = StartProcessBoost(history=10)
    rng = np.random.default_rng(3)
    # A slowly turning innovation of size about 1 (a model error): changes about 0.05.
    drift = [np.array([np.cos(0.05 * k), np.sin(0.05 * k), 0.2]) for k in range(30)]
    noise = [rng.normal(size=3) for _ in range(30)]
    states = {}
    for name, innovations in (("drift", drift), ("noise", noise)):
        state = BoostState()
        for step, innovation in enumerate(innovations, start=1):
            state, _ = observe_innovation(boost, state, step, innovation)
            if step == 5:
                assert smooth(boost, state)  # 4 changes: too few to judge (5 needed), so smooth
        states[name] = state
        assert len(state.sizes) == 10 and len(state.changes) == 10
    assert smooth(boost, states["drift"]) and not smooth(boost, states["noise"])
    ratio = np.median(states["noise"].changes) / np.median(states["noise"].sizes)
    assert 0.8 < ratio < 2.5  # white noise: about sqrt(2)
    # A threshold above the noise's ratio counts the noise as smooth too; None never reduces.
    assert smooth(StartProcessBoost(smooth_ratio=5.0), states["noise"])
    assert not smooth(StartProcessBoost(smooth_scale=None), states["drift"])


def test_the_innovations_are_judged_from_half_the_history_on():
    """Innovations alternating between +1 and -1 (changes of 2, twice their size: not smooth)
    count as smooth while fewer than 5 changes are in (history 10), and not from the 5th on."""
    boost = StartProcessBoost(history=10)
    state, judged = BoostState(), []
    for step in range(1, 9):
        state, _ = observe_innovation(boost, state, step, np.array([(-1.0) ** step]))
        judged.append((len(state.changes), smooth(boost, state)))
    assert judged == [(0, True), (1, True), (2, True), (3, True), (4, True)] + [(n, False) for n in (5, 6, 7)]


@pytest.mark.parametrize(
    "fields, message",
    [
        (dict(smooth_scale=-0.1), r"smooth_scale: expected None or a number in \[0, 1\] .*got -0.1"),
        (dict(smooth_scale=1.5), r"smooth_scale: expected None or a number in \[0, 1\] .*got 1.5"),
        (dict(smooth_scale="0.1"), r"smooth_scale: expected None or a number in \[0, 1\] .*got '0.1'"),
        (dict(smooth_scale=True), r"smooth_scale: expected None or a number in \[0, 1\] .*got True"),
        (dict(smooth_ratio=-1.0), "smooth_ratio: expected a positive number"),
        (dict(threshold=0.0), "threshold: expected a positive number"),
        (dict(scale=-1.0), "scale: expected a positive number"),
        (dict(history=1), r"history: expected an integer >= 2, got 1"),
        (dict(steps=0), r"steps: expected an integer >= 1, got 0"),
        (dict(steps=2.5), r"steps: expected an integer >= 1, got 2.5"),
    ],
)
def test_bad_boost_settings_are_named(fields, message):
    with pytest.raises(ValueError, match=message):
        StartProcessBoost(**fields)


def test_a_scenario_files_boost_round_trips_and_bad_entries_are_named():
    assert FilterSpec.from_dict({"start_process_boost": True}).start_process_boost == StartProcessBoost()
    assert FilterSpec.from_dict({"start_process_boost": False}).start_process_boost is None
    spec = FilterSpec.from_dict({"start_process_boost": {"threshold": 8, "steps": 30}})
    assert spec.start_process_boost == StartProcessBoost(threshold=8, steps=30)
    assert FilterSpec.from_dict(spec.to_dict()) == spec
    fixed = FilterSpec.from_dict({"start_process_boost": {"smooth_scale": None, "smooth_ratio": 0.8}})
    assert fixed.start_process_boost == StartProcessBoost(smooth_scale=None, smooth_ratio=0.8)
    assert FilterSpec.from_dict(fixed.to_dict()) == fixed
    zero = FilterSpec.from_dict({"start_process_boost": {"smooth_scale": 0}})
    assert zero.start_process_boost.smooth_scale == 0.0
    for value, shown in ((1.0000001, "1.0000001"), (-0.5, "-0.5"), (True, "true"), ("0.1", "'0.1'")):
        expected = rf"start_process_boost.smooth_scale: expected null or a number in \[0, 1\], got {shown}$"
        with pytest.raises(ScenarioError, match=expected):
            FilterSpec.from_dict({"start_process_boost": {"smooth_scale": value}})
    with pytest.raises(ScenarioError, match=r"filter.start_process_boost: unknown key 'window'"):
        FilterSpec.from_dict({"start_process_boost": {"window": 20}})
    with pytest.raises(ScenarioError, match=r"filter.start_process_boost.history: expected an integer >= 2"):
        FilterSpec.from_dict({"start_process_boost": {"history": 1}})
    with pytest.raises(ScenarioError, match=r"filter.start_process_boost: expected a JSON object"):
        FilterSpec.from_dict({"start_process_boost": "yes"})


def _constant_goal(name):
    """Reference scenario ``name`` without the goal's random walk: the boost was built and
    measured for a constant goal, where only the start state can follow a switch."""
    scenario = reference_scenario(name)
    return scenario.with_overrides(filter=dataclasses.replace(scenario.filter, Q_goal_position=0.0))


R2 = _constant_goal("r2")
R4 = _constant_goal("r4")  # the two-switches schedule: switches at 50 and 80, T = 120


#: The boost alone, with a fixed small drift in between (no reduction while smooth).
FIXED = StartProcessBoost(smooth_scale=None)


def _with_boost(scenario, boost, Q_start=None):
    return scenario.with_overrides(
        filter=dataclasses.replace(scenario.filter, start_process_boost=boost, Q_start=Q_start)
    )


def _core_estimator(scenario, **options):
    """The framework-free estimator of ``scenario`` (as its Drake system builds it)."""
    from oip_drake.estimator import ShiftingHorizonEstimator

    model = scenario.model_instance()
    return ShiftingHorizonEstimator(
        model, dt=scenario.dt, horizon=scenario.horizon, memory=scenario.memory,
        initial_theta=scenario.initial_theta(model), filter_settings=scenario.filter_settings(model),
        **options,
    )  # fmt: skip


def test_a_boost_that_never_fires_changes_nothing():
    never = simulate(_with_boost(R2, StartProcessBoost(threshold=1e6, smooth_scale=None)))
    plain = simulate(R2)
    assert never.boost_detections == []
    np.testing.assert_array_equal(never.theta, plain.theta)
    np.testing.assert_array_equal(never.parameter_covariance, plain.parameter_covariance)


def test_the_boost_finds_r4s_switches_and_follows_them_where_the_small_drift_alone_does_not():
    """R4 at noise 0 with Q_xi = R / 50: with the boost the window follows the second switch and
    ends at the goal; without it xi stays on the old plan (the same drift, the same first goal)."""
    small = R4.filter.R / 50
    boosted_run = simulate(_with_boost(R4, FIXED, Q_start=small))
    alone = simulate(_with_boost(R4, None, Q_start=small))
    assert boosted_run.boost_detections[0] == 51  # the first update that sees the new plan
    assert any(80 < step <= 83 for step in boosted_run.boost_detections)
    assert set(boosted_run.status[1:]) == {"updated"}
    np.testing.assert_array_equal(boosted_run.goal_error[:52], alone.goal_error[:52])  # no boost yet
    assert np.mean(boosted_run.goal_error[80:90]) < 0.5 * np.mean(alone.goal_error[80:90])
    assert boosted_run.goal_error[-1] < 0.2 * alone.goal_error[-1]
    assert boosted_run.to_json_dict()["boost_detections"] == boosted_run.boost_detections


def test_the_core_estimator_reports_where_the_boost_acts_as_the_drake_system_does():
    """Fed the simulation's observations, the framework-free estimator detects at the same steps
    as the LeafSystem; exactly the window shifts of the 20 steps after each detection (not the
    detection's own) take the boosted Q_xi, and the others the reduced one exactly where the
    innovations reported so far are smooth (recomputed here from the reports; with a smoothness
    ratio of 0.1, at noise 0 some are, some are not)."""
    scenario = _with_boost(R4, StartProcessBoost(smooth_ratio=0.1))
    run = simulate(scenario)
    estimator = _core_estimator(scenario)
    reports = [estimator.update(observation) for observation in run.observation]
    detections = [report.step for report in reports if report.boost_detection]
    assert detections == run.boost_detections
    boosted_steps = [report.step for report in reports if report.start_boosted]
    expected = sorted(
        {k for d in detections for k in range(d + 1, d + 21)}
        & set(range(scenario.memory + 1, scenario.horizon - 1))
    )
    assert boosted_steps == expected
    np.testing.assert_array_equal(reports[-1].theta, run.theta[-1])
    innovations, reduced = [], []
    for previous, report in itertools.pairwise(reports):
        if previous.innovation is not None and np.isfinite(previous.innovation).all():
            innovations.append(previous.innovation)
        sizes = [np.linalg.norm(e) for e in innovations]
        changes = [np.linalg.norm(b - a) for a, b in itertools.pairwise(innovations)]
        if report.start_drift and not report.start_boosted:
            is_smooth = len(changes) < 5 or np.median(changes[-10:]) <= 0.1 * np.median(sizes[-10:])
            assert report.start_drift == ("reduced" if is_smooth else "settings"), report.step
            reduced.append(is_smooth)
    assert len(reduced) > 15 and 0 < np.mean(reduced) < 1  # both kinds of shift are checked
    shifted = [r.step for r in reports if r.start_drift]
    assert shifted == list(range(scenario.memory, scenario.horizon - 1))  # the first at k = T_m
    assert run.start_drift == [report.start_drift for report in reports]  # the status output's


def test_the_reduced_drift_is_smooth_scale_times_q_start():
    """R4 at noise 0 (every unboosted shift reduced) with the default boost is R4 with the boost
    alone and Q_start = R / 50 = 0.02 R: the same detections, theta to rounding."""
    reduced = simulate(_with_boost(R4, StartProcessBoost()))
    fixed = simulate(_with_boost(R4, FIXED, Q_start=R4.filter.R / 50))
    assert set(reduced.start_drift) == {"", "reduced", "boosted"}
    assert set(fixed.start_drift) == {"", "settings", "boosted"}
    assert reduced.boost_detections == fixed.boost_detections != []
    np.testing.assert_allclose(reduced.theta, fixed.theta, rtol=1e-10, atol=1e-12)
    plain = simulate(R4)
    assert np.abs(plain.theta - fixed.theta).max() > 1e-3  # a drift of R / 50 changes the run


def test_a_smooth_scale_of_one_reduces_nothing_and_is_not_reported_as_reduced():
    """smooth_scale 1 adds Q_xi itself on smooth innovations: the run is the boost alone's
    (FIXED, no smooth scale), bit for bit, and its shifts say "settings", not "reduced"."""
    unit = simulate(_with_boost(R4, StartProcessBoost(smooth_scale=1.0)))
    fixed = simulate(_with_boost(R4, FIXED))
    assert set(unit.start_drift) == {"", "settings", "boosted"}
    assert unit.start_drift == fixed.start_drift
    np.testing.assert_array_equal(unit.theta, fixed.theta)


@pytest.mark.parametrize("name, start_state", [("r3", "estimated"), ("r2", "observed")])
def test_no_drift_is_reported_where_no_start_state_moves(name, start_state):
    """The full horizon (R3) never shifts its window; the observed start state has no xi."""
    scenario = reference_scenario(name).with_overrides(start_state=start_state)
    assert set(simulate(_with_boost(scenario, StartProcessBoost())).start_drift) == {""}


def test_the_drift_is_reduced_on_exact_data_and_not_under_noise():
    """R2 at noise 0 (a model error: smooth innovations) and R2 through normal noise 0.05 (white
    ones): outside the boosts the reduced Q_xi acts on every window shift of the first and on
    none of the second. With noise the detector fires only just after the first window shifts
    (k = 10), where the innovations grow at once, and the goal ends about where the plain
    estimator's does."""
    fractions = {}
    for name in ("r2", "r2-noisy"):
        scenario = _with_boost(_constant_goal(name), StartProcessBoost())
        run = simulate(scenario)
        estimator = _core_estimator(scenario)
        drifts = [estimator.update(observation).start_drift for observation in run.observation]
        unboosted = [drift for drift in drifts if drift in ("reduced", "settings")]
        assert len(unboosted) > 40
        fractions[name] = np.mean([drift == "reduced" for drift in unboosted])
        if name == "r2-noisy":
            assert run.boost_detections and max(run.boost_detections) < 20
            plain = simulate(_constant_goal(name))
            assert run.goal_error[-1] < 1.2 * plain.goal_error[-1]
    assert fractions == {"r2": 1.0, "r2-noisy": 0.0}


def test_a_boost_below_the_drift_and_one_without_moving_windows_are_handled():
    from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator

    model = R2.model_instance()
    settings = FilterSettings.from_scalars(model, Q_start=1e-5)  # Q_xi 1e-5, the boost 10 R = 1e-6
    with pytest.raises(ValueError, match=r"boosted drift .* is below start_process_covariance"):
        ShiftingHorizonEstimator(
            model, dt=0.15, horizon=20, memory=5, initial_theta=model.default_theta(),
            filter_settings=dataclasses.replace(settings, start_process_boost=StartProcessBoost()),
        )  # fmt: skip
    # The full horizon never shifts its window: the boost has nothing to act on and stays off.
    full = simulate(_with_boost(reference_scenario("r3"), StartProcessBoost()))
    assert full.boost_detections == []


def test_a_gated_innovation_is_seen_by_the_detector():
    """As adaptive memory's detector does: a switch's innovations are the ones a gate rejects."""
    from oip_drake.estimator import STATUS_SKIPPED_GATE

    scenario = _with_boost(R4, FIXED, Q_start=R4.filter.R / 50)
    observations = simulate(scenario).observation
    # At noise 0 the normalised innovation is about 1e4; the second switch's more.
    estimator = _core_estimator(scenario, innovation_gate=5e4)
    reports = [estimator.update(observation) for observation in observations[:80]]
    assert reports[77].status == STATUS_SKIPPED_GATE and reports[77].boost_detection
    assert reports[78].status == STATUS_SKIPPED_GATE and reports[78].start_boosted  # a held shift, boosted


def test_with_the_goal_walk_the_boost_still_detects_r4s_switches_at_once():
    """The default estimator (the goal's random walk) with the boost: the detector fires at the
    first update that sees each new plan, every update is made, and the goal ends where the walk
    alone ends it (measured: final err13 1.56e-4 against 1.60e-4; the mean err13 over the 10 steps
    after the switches 46.8 / 50.1 against 41.8 / 47.2)."""
    walking = reference_scenario("r4")
    boosted_run = simulate(_with_boost(walking, StartProcessBoost()))
    alone = simulate(walking)
    assert boosted_run.boost_detections[0] == 51 and 81 in boosted_run.boost_detections
    assert set(boosted_run.status[1:]) == {"updated"}
    assert boosted_run.goal_error[-1] < 1.2 * alone.goal_error[-1]
    assert np.mean(boosted_run.goal_error[50:60]) < 1.2 * np.mean(alone.goal_error[50:60])
