"""Adaptive memory: the change detector, its calibration, the window rule and the estimator with it."""

import math
from dataclasses import replace

import numpy as np
import pytest
from conftest import R3_SCHEDULE, default_guess, goal_errors

from oip_drake.adaptive_memory import (
    AdaptiveMemory,
    DetectorState,
    calibrated_threshold,
    detect,
    level_variance,
    matched_inflation,
    memory_json,
    window_start,
)
from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
from oip_drake.scenarios import Scenario, ScenarioError, reference_scenario


def run_detector(settings, values, dof, current_start=0):
    threshold = settings.resolved_threshold(dof)
    detector, found = DetectorState(), []
    for step, value in enumerate(values, start=1):
        detector, detected = detect(settings, detector, step, float(value), dof, threshold, current_start)
        if detected:
            found.append(step)
    return detector, found


# --- settings ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "field, value",
    [
        ("false_alarm_rate", 0.0), ("false_alarm_rate", 1.0), ("threshold", -1.0), ("drift", -0.1),
        ("baseline_rate", 0.0), ("baseline_rate", 1.5), ("min_memory", 0), ("min_memory", 2.5),
        ("max_memory", 1), ("max_lookback", 0), ("goal_variance", -1.0), ("goal_variance", math.inf),
        ("inflated_entries", "all"), ("update_in_new_window", 1), ("inflation_rule", "auto"),
        ("full_inflation_level", 0.0), ("full_inflation_level", math.nan), ("spread_rate", 0.0),
        ("spread_rate", 1.5),
    ],
)  # fmt: skip
def test_bad_settings_are_rejected_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        AdaptiveMemory(**{field: value})


def test_memory_json_names_only_the_changed_settings():
    assert memory_json(AdaptiveMemory()) == "adaptive"
    assert memory_json(AdaptiveMemory(min_memory=4)) == {"adaptive": {"min_memory": 4}}
    assert memory_json(10) == 10 and memory_json(None) is None


# --- the detector -----------------------------------------------------------------------------------


@pytest.mark.parametrize("dof, rate", [(3, 0.01), (13, 0.01), (3, 0.005), (13, 0.005)])
def test_calibrated_threshold_holds_its_false_alarm_rate_on_fresh_draws(dof, rate):
    """The calibration's own draws are seeded; fresh chi-square draws (another seed) of a consistent
    filter alarm at about the target rate (0.005 is the default)."""
    settings = AdaptiveMemory(false_alarm_rate=rate)
    values = np.random.default_rng(7).chisquare(dof, 40000)
    threshold = settings.resolved_threshold(dof)
    detector, alarms = DetectorState(), 0
    for step, value in enumerate(values, start=1):
        detector, detected = detect(settings, detector, step, float(value), dof, threshold, 0)
        # The refractory period (min_memory - 1 = 1 update) is not in the calibration.
        if detected:
            alarms += 1
    measured = alarms / len(values)
    # Measured 0.90-1.02 times the rate; with 200-400 expected alarms one standard deviation is 5-7 %.
    assert 0.75 * rate < measured < 1.25 * rate, measured


def test_calibration_is_deterministic_and_a_lower_rate_needs_a_higher_threshold():
    calibrated_threshold.cache_clear()
    first = calibrated_threshold(13, 0.01, 0.25, 0.2)
    calibrated_threshold.cache_clear()
    assert calibrated_threshold(13, 0.01, 0.25, 0.2) == first
    assert calibrated_threshold(13, 0.001, 0.25, 0.2) > first
    with pytest.raises(ValueError, match="degrees_of_freedom"):
        calibrated_threshold(0, 0.01, 0.25, 0.2)


def test_a_jump_in_the_innovations_is_detected_at_once_with_the_switch_time():
    """Consistent innovations, then 20 times larger from step 60: detected within 2 steps, the
    switch time estimated at 60 (the first step of the excursion). Before it, false alarms at
    about the calibrated rate (0.5 %) may occur."""
    rng = np.random.default_rng(3)
    values = np.concatenate([rng.chisquare(13, 59), 20 * rng.chisquare(13, 20)])
    detector, found = run_detector(AdaptiveMemory(), values, 13)
    assert len([k for k in found if k < 60]) <= 2, found
    hit = next(k for k in found if k >= 60)
    assert hit <= 61, found
    step, statistic, switch = detector.detections[found.index(hit)]
    assert step == hit and statistic > AdaptiveMemory().resolved_threshold(13)
    assert switch == 60


def test_a_level_that_drifts_slowly_is_followed_not_detected():
    """Innovations growing 2 % per step (an estimate converging or a filter mis-scaled by a slowly
    changing factor) move the baseline; no detection."""
    values = 13 * 1.02 ** np.arange(100)
    _, found = run_detector(AdaptiveMemory(), values, 13)
    assert found == []


def test_level_variance_is_the_trigamma_function_at_half_the_degrees_of_freedom():
    # The asymptotic series is cut after the x^-9 term: about 2e-10 relative at x = 6.
    assert level_variance(1) == pytest.approx(math.pi**2 / 2, rel=5e-10)  # trigamma(1/2)
    assert level_variance(2) == pytest.approx(math.pi**2 / 6, rel=5e-10)  # trigamma(1)
    draws = np.log(np.random.default_rng(11).chisquare(13, 400_000) / 13)
    assert level_variance(13) == pytest.approx(draws.var(), rel=0.01)


def test_the_spread_keeps_a_widely_varying_level_from_alarming_but_not_a_jump():
    """Levels that vary 4 times more than chi-square's (as noise-free innovations do): the spread
    scaling cuts the alarms against the unscaled detector; a jump of e^8 is still found at once."""
    rng = np.random.default_rng(4)
    wide = 13 * np.exp(4 * math.sqrt(level_variance(13)) * rng.standard_normal(600))
    _, scaled = run_detector(AdaptiveMemory(), wide, 13)
    _, unscaled = run_detector(AdaptiveMemory(spread_rate=None), wide, 13)
    assert len(scaled) < 0.5 * len(unscaled), (len(scaled), len(unscaled))
    jump = np.concatenate([wide[:300], wide[300:320] * math.exp(8.0)])
    _, found = run_detector(AdaptiveMemory(), jump, 13)
    assert 301 in found, found[-5:]


def test_after_a_detection_none_follows_within_min_memory_and_the_switch_is_bounded():
    """A level rising e^3 per step from step 31 would be detected at every step; with min_memory
    4 the detections are 4 apart, with 1 they follow each other."""
    values = np.concatenate([np.full(30, 13.0), 13.0 * np.exp(3.0 * np.arange(1, 16))])
    _, every_step = run_detector(AdaptiveMemory(min_memory=1), values, 13)
    assert np.all(np.diff(every_step) == 1) and len(every_step) >= 10, every_step
    settings = AdaptiveMemory(min_memory=4, max_lookback=3)
    detector, found = run_detector(settings, values, 13, current_start=29)
    assert np.all(np.diff(found) == 4), found
    for step, _, switch in detector.detections:
        assert max(step - 3, 29) <= switch <= step
    # A non-finite or zero innovation changes nothing.
    same, detected = detect(settings, detector, 99, float("nan"), 13, 1.0, 0)
    assert same == detector and not detected
    same, detected = detect(settings, detector, 99, 0.0, 13, 1.0, 0)
    assert same == detector and not detected


def test_window_rule():
    settings = AdaptiveMemory(min_memory=3, max_memory=20)
    assert window_start(settings, DetectorState(), 1) == 0
    assert window_start(settings, DetectorState(), 15) == 0
    assert window_start(settings, DetectorState(), 30) == 10  # the cap
    restarted = DetectorState(restart=40)
    assert window_start(settings, restarted, 41) == 38  # at least min_memory steps
    assert window_start(settings, restarted, 50) == 40  # then it grows from the restart
    assert window_start(AdaptiveMemory(), restarted, 500) == 40  # no cap by default


# --- the estimator ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def r4_runs(quadrotor, r3_states):
    """R4's observations (noise 0) with adaptive memory, with T_m = 10, and with adaptive memory
    that keeps the detecting update of the old window."""

    def run(memory):
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=120, memory=memory, initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor),
        )  # fmt: skip
        return estimator, [estimator.update(r3_states[k]) for k in range(120)]

    return run("adaptive"), run(10), run(AdaptiveMemory(update_in_new_window=False))


def test_adaptive_memory_detects_r4s_switches_and_restarts_the_window(r4_runs):
    (estimator, reports), _, _ = r4_runs
    detections = [r.step for r in reports if r.detection]
    for switch in (50, 80):
        assert any(switch <= d <= switch + 3 for d in detections), detections
    assert len(detections) <= 5, detections  # the start transient, the two switches, few others
    assert estimator.state.detector.detections[-1][0] == detections[-1]
    min_memory = estimator.memory.min_memory
    for report in reports:
        if report.detection and report.step + 1 < 120:
            switch = estimator.state.detector.detections[detections.index(report.step)][2]
            # The update is made again in the restarted window: it starts at the estimated switch,
            # or min_memory back if that is later; so does the next one.
            assert report.window_start == max(0, min(switch, report.step - min_memory))
            following = reports[report.step + 1]
            assert following.window_start == max(0, min(switch, report.step + 1 - min_memory))
    # Between detections the window grows: the memory in use rises by one per update.
    last = detections[-1]
    memory = [r.prediction_index for r in reports[last + 4 : 120]]
    assert np.all(np.diff(memory) == 1), memory
    assert all(r.status == "updated" for r in reports[1:])


def test_adaptive_memory_recovers_faster_after_r4s_switches_than_t_m_10(quadrotor, r4_runs):
    (_, adaptive), (_, fixed), _ = r4_runs
    err_adaptive, _ = goal_errors(quadrotor, adaptive, R3_SCHEDULE)
    err_fixed, _ = goal_errors(quadrotor, fixed, R3_SCHEDULE)
    for switch in (50, 80):
        after = slice(switch + 1, switch + 11)
        assert err_adaptive[after].mean() < 0.5 * err_fixed[after].mean(), switch
    assert err_adaptive[-1] < err_fixed[-1]


def test_a_detection_inflates_the_goal_position_block_and_removes_its_correlations(quadrotor, r4_runs):
    """Keeping the old window's update, the covariance after a detection is the inflated one."""
    _, _, (estimator, reports) = r4_runs
    layout = quadrotor.parameter_layout
    goal_positions = [layout.goal_slice.start + i for i in quadrotor.goal_position_indices]
    prior = estimator.filter_settings.initial_covariance
    detected = [r for r in reports if r.detection]
    assert detected
    for report in detected:
        P = report.covariance
        # Noise-free data: the innovations are far above what R = 1e-7 explains, so every
        # detection gets the whole inflation (the matched rule's exception).
        assert report.goal_inflation == estimator.memory.goal_variance
        shape = np.diag(prior)[goal_positions] / np.diag(prior)[goal_positions].max()
        assert np.all(np.diag(P)[goal_positions] >= report.goal_inflation * shape)
        others = [i for i in range(quadrotor.parameter_size) if i not in goal_positions]
        assert np.all(P[np.ix_(goal_positions, others)] == 0.0)
        assert np.linalg.eigvalsh(P).min() >= -1e-12 * np.abs(P).max()


def test_the_update_in_the_new_window_moves_the_goal_at_the_detection(quadrotor, r4_runs):
    """The default makes the detecting update again in the restarted window: at the detections
    after R4's switches the goal error falls at once, while keeping the old window's update it
    has not moved yet."""
    (_, again), _, (_, kept) = r4_runs
    err_again, _ = goal_errors(quadrotor, again, R3_SCHEDULE)
    err_kept, _ = goal_errors(quadrotor, kept, R3_SCHEDULE)
    for switch in (50, 80):
        hit = next(r.step for r in again if r.detection and r.step >= switch)
        assert err_again[hit] < 0.75 * err_again[switch], (switch, err_again[hit], err_again[switch])
        assert err_again[hit] < 0.75 * err_kept[hit], (switch, err_again[hit], err_kept[hit])


# --- the matched inflation -------------------------------------------------------------------------


def negative_log_likelihood(c, innovation, base, goal):
    """-2 log N(e; 0, S0 + c G) up to a constant, computed directly (not via the eigenvalues)."""
    covariance = base + c * goal
    return np.linalg.slogdet(covariance)[1] + innovation @ np.linalg.solve(covariance, innovation)


@pytest.mark.parametrize(
    "e, expected", [(3.0, 4.0), (0.5, 0.0), (1.0, 0.0), (30.0, 100.0)]
)  # fmt: skip
def test_matched_inflation_in_one_dimension_is_the_closed_form(e, expected):
    """m = 1, S0 = 1, G = 2: the likelihood is largest at 1 + 2c = e^2, c = (e^2 - 1) / 2,
    clipped to [0, 100]."""
    c = matched_inflation(np.array([e]), np.array([[1.0]]), np.array([[2.0]]), 100.0)
    assert c == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_matched_inflation_maximises_the_likelihood_of_the_innovation():
    """Against a dense scan of the directly computed likelihood, for random problems."""
    rng = np.random.default_rng(5)
    for _ in range(20):
        m, k = 6, 3
        root = rng.normal(size=(m, m))
        base = root @ root.T + 0.1 * np.eye(m)
        columns = rng.normal(size=(m, k))
        goal = columns @ np.diag(rng.uniform(0.1, 2.0, k)) @ columns.T
        innovation = rng.normal(size=m) * rng.uniform(0.5, 5.0) + columns @ rng.normal(size=k) * 3.0
        c = matched_inflation(innovation, base, goal, 100.0)
        assert 0.0 <= c <= 100.0
        scan = np.concatenate([[0.0], np.geomspace(1e-6, 100.0, 4000)])
        best = min(negative_log_likelihood(x, innovation, base, goal) for x in scan)
        assert negative_log_likelihood(c, innovation, base, goal) <= best + 1e-9


def test_an_innovation_the_goal_cannot_explain_gets_no_inflation_however_large():
    goal = np.diag([1.0, 0.0, 0.0])
    for size in (1.0, 10.0, 1e4):
        assert matched_inflation(np.array([0.0, size, size]), np.eye(3), goal, 100.0) == 0.0
    along = [matched_inflation(np.array([size, 0.0, 0.0]), np.eye(3), goal, 100.0) for size in (2, 4, 8)]
    assert along[0] < along[1] < along[2]


def test_the_matched_rule_sizes_each_detection_and_reports_it(quadrotor, r3_states, monkeypatch):
    """R3 without noise: with the full-inflation exception switched off, detections get
    variances below ``goal_variance`` (matched to their innovations), the covariance is inflated
    by the reported variance, and the fixed rule always uses ``goal_variance``."""
    used = []
    inflated_goal = ShiftingHorizonEstimator._inflated_goal

    def recording(self, covariance, state, factor):
        if factor:  # factor 0: the matched rule's own S0 (correlations removed, nothing added)
            used.append(factor)
        return inflated_goal(self, covariance, state, factor)

    monkeypatch.setattr(ShiftingHorizonEstimator, "_inflated_goal", recording)
    settings = FilterSettings.from_scalars(quadrotor)
    goal_positions = [
        quadrotor.parameter_layout.goal_slice.start + i for i in quadrotor.goal_position_indices
    ]
    prior = np.diag(settings.initial_covariance)[goal_positions]
    shape = prior / prior.max()
    factors = {}
    for rule, level in (("matched", 1e12), ("fixed", 10.0)):
        memory = AdaptiveMemory(inflation_rule=rule, full_inflation_level=level, update_in_new_window=False)
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=120, memory=memory, initial_theta=default_guess(quadrotor),
            filter_settings=settings,
        )  # fmt: skip
        used.clear()
        reports = [estimator.update(r3_states[k]) for k in range(100)]
        detected = [r for r in reports if r.detection]
        assert detected
        # Each detection inflates the held covariance and the updated one, by its own factor.
        reported = [r.goal_inflation for r in detected if r.goal_inflation]
        assert used == [c for c in reported for _ in range(2)], (used, reported)
        assert all(math.isnan(r.goal_inflation) for r in reports if not r.detection)
        for report in detected:
            assert 0.0 <= report.goal_inflation <= memory.goal_variance
            assert np.all(np.diag(report.covariance)[goal_positions] >= report.goal_inflation * shape)
        factors[rule] = [r.goal_inflation for r in detected]
    assert any(0 < v < 0.5 * AdaptiveMemory().goal_variance for v in factors["matched"]), factors
    assert factors["fixed"] == [AdaptiveMemory().goal_variance] * len(factors["fixed"])


def test_a_rejected_update_holds_the_covariance_with_the_matched_inflation(quadrotor, r3_states):
    """A gate that rejects every update: theta and its covariance are held (the start state's
    block moves with the window), and at a detection P's goal block gets exactly the reported
    variance times P0's shape, its correlations removed. (The
    held estimate falls ever further behind, so the matched variance is large: a high bound
    keeps it inside.) A constant goal (no random walk), so that a held P is exactly held."""
    settings = replace(FilterSettings.from_scalars(quadrotor), goal_random_walk=0.0)
    memory = AdaptiveMemory(full_inflation_level=1e12, goal_variance=1e5)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=120, memory=memory, initial_theta=default_guess(quadrotor),
        filter_settings=settings, innovation_gate=1e-9,
    )  # fmt: skip
    layout = quadrotor.parameter_layout
    goal = [layout.goal_slice.start + i for i in quadrotor.goal_position_indices]
    others = [i for i in range(estimator.state.covariance.shape[0]) if i not in goal]
    D = settings.initial_covariance[np.ix_(goal, goal)]
    D = D / np.diag(D).max()
    factors = []
    for k in range(80):
        before = estimator.state.covariance.copy()
        report = estimator.update(r3_states[k])
        if report.detection:
            after = estimator.state.covariance
            assert report.status == "skipped-innovation-gate"
            factors.append(report.goal_inflation)
            np.testing.assert_allclose(
                after[np.ix_(goal, goal)], before[np.ix_(goal, goal)] + report.goal_inflation * D, rtol=1e-12
            )
            assert np.all(after[np.ix_(goal, others)] == 0.0)
            np.testing.assert_array_equal(after[np.ix_(others, others)], before[np.ix_(others, others)])
    assert factors and any(0 < c < memory.goal_variance for c in factors), factors


def test_fixed_memory_reports_no_detector(r4_runs):
    _, (estimator, reports), _ = r4_runs
    assert estimator.state.detector is None and estimator.detector_threshold is None
    assert not any(r.detection for r in reports)
    assert all(math.isnan(r.detector_statistic) for r in reports)


def test_adaptive_memory_is_deterministic(quadrotor, r3_states):
    def run():
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=120, memory="adaptive", initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor),
        )  # fmt: skip
        reports = [estimator.update(r3_states[k]) for k in range(60)]
        return np.array([r.theta for r in reports]), [r.step for r in reports if r.detection]

    (theta_a, found_a), (theta_b, found_b) = run(), run()
    assert found_a == found_b and np.array_equal(theta_a, theta_b)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(memory="sometimes"), "memory"),
        (dict(memory=0), "memory"),
        (dict(memory="adaptive", residual_convention="reference-code"), "adaptive memory needs"),
    ],
)
def test_bad_memory_arguments(quadrotor, kwargs, match):
    arguments = dict(
        dt=0.15, horizon=20, memory=10, initial_theta=default_guess(quadrotor),
        filter_settings=FilterSettings.from_scalars(quadrotor),
    )  # fmt: skip
    with pytest.raises(ValueError, match=match):
        ShiftingHorizonEstimator(quadrotor, **{**arguments, **kwargs})


# --- scenarios, results and the command line --------------------------------------------------------


def test_scenario_memory_adaptive_round_trips():
    base = reference_scenario("r4")
    plain = base.with_overrides(memory="adaptive")
    assert plain.memory == AdaptiveMemory() and plain.to_dict()["memory"] == "adaptive"
    assert Scenario.from_dict(plain.to_dict()) == plain
    tuned = Scenario.from_dict(
        {**base.to_dict(), "memory": {"adaptive": {"min_memory": 5, "max_memory": 30}}}
    )
    assert tuned.memory == AdaptiveMemory(min_memory=5, max_memory=30)
    assert Scenario.from_dict(tuned.to_dict()) == tuned


@pytest.mark.parametrize(
    "memory, match",
    [
        ("adaptiv", "memory"),
        ({"adaptive": {"speed": 1}}, "memory.adaptive: unknown key 'speed'"),
        ({"adaptive": {"min_memory": 0}}, "memory.adaptive: min_memory"),
        ({"fast": {}}, "memory: unknown key 'fast'"),
    ],
)
def test_scenario_memory_errors_name_the_key(memory, match):
    with pytest.raises(ScenarioError, match=match):
        Scenario.from_dict({**reference_scenario("r4").to_dict(), "memory": memory})
    with pytest.raises(ScenarioError, match="adaptive memory needs"):
        reference_scenario("r4").with_overrides(memory="adaptive", residual_convention="reference-code")


def test_results_report_detections_and_the_memory_in_use(tmp_path):
    from oip_drake.diagrams import simulate

    r4 = reference_scenario("r4")
    scenario = r4.with_overrides(memory="adaptive", horizon=60, goal_schedule=r4.goal_schedule[:2])
    results = simulate(scenario)
    steps = [d["step"] for d in results.detections]
    assert any(50 <= k <= 53 for k in steps), steps
    data = results.to_json_dict()
    assert data["detections"] == results.detections and data["scenario"]["memory"] == "adaptive"
    # Noise-free data: every detection takes the whole inflation (the matched rule's exception).
    assert all(d["inflation"] == AdaptiveMemory().goal_variance for d in results.detections)
    memory = data["memory_in_use"]
    assert memory[0] is None and memory[1] == 1
    restart = steps[-1] + 1
    assert memory[restart] <= AdaptiveMemory().max_lookback + 1
    results.write_json(tmp_path / "results.json")


def test_cli_memory_adaptive(tmp_path, capsys):
    from oip_drake.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "r2", "--memory", "adaptive", "--no-plots", "--out", str(out)]) == 0
    import json

    data = json.loads((out / "results.json").read_text())
    assert data["scenario"]["memory"] == "adaptive" and data["detections"]
    steps = ", ".join(str(detection["step"]) for detection in data["detections"])
    assert f"goal switches detected at k = {steps}\n" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["simulate", "r2", "--memory", "sometimes", "--no-plots", "--out", str(out)])


def test_the_inflation_takes_the_shape_of_the_runs_own_p0(quadrotor, r3_states):
    """The Drake system's P0 is a Context parameter: its runs inflate in the shape of their own
    P0 (so trials of a study sharing one built diagram stay independent of which built it).
    A gate that rejects every update holds P, so that a detection adds exactly v times the
    shape: P0's goal-position block scaled to a largest diagonal entry of 1 (a constant goal:
    no random walk adds to P)."""
    from oip_drake.systems import IntentionEstimator

    settings = replace(FilterSettings.from_scalars(quadrotor), goal_random_walk=0.0)
    arguments = dict(
        dt=0.15, horizon=60, memory=AdaptiveMemory(update_in_new_window=False),
        initial_theta=default_guess(quadrotor), filter_settings=settings, innovation_gate=1e-9,
    )  # fmt: skip
    goal = [quadrotor.parameter_layout.goal_slice.start + i for i in quadrotor.goal_position_indices]
    system = IntentionEstimator(quadrotor, **arguments)
    context = system.CreateDefaultContext()
    wider = 3.0 * settings.initial_covariance
    wider[goal[0], goal[0]] *= 4.0  # a prior 4 times wider along x than along y and z
    system.set_initial_covariance(context, wider)
    state = system.initial_state(context)
    assert np.array_equal(state.initial_covariance, wider)

    core = ShiftingHorizonEstimator(quadrotor, **arguments)
    for prior, shape in ((core.initial_state(), [1.0, 1.0, 1.0]), (state, [1.0, 0.25, 0.25])):
        for k in range(60):
            before = prior.covariance
            prior, report = core.advance(prior, r3_states[k])
            if report.detection:
                added = np.diag(prior.covariance - before)[goal]
                np.testing.assert_allclose(added, report.goal_inflation * np.array(shape), rtol=1e-9)
                assert report.goal_inflation > 0
                break
        else:
            pytest.fail("no detection")


def test_the_detector_sees_each_update_once_also_gated_ones(quadrotor, r3_states, monkeypatch):
    """One detector step per update: the second pass after a detection does not feed it again,
    and an innovation the gate rejects still reaches it."""
    import oip_drake.estimator as core

    calls = []

    def counting(*args, **kwargs):
        calls.append(args[2])
        return detect(*args, **kwargs)

    monkeypatch.setattr(core, "detect", counting)
    for gate in (None, 1e-9):
        calls.clear()
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=120, memory="adaptive", initial_theta=default_guess(quadrotor),
            filter_settings=FilterSettings.from_scalars(quadrotor), innovation_gate=gate,
        )  # fmt: skip
        reports = [estimator.update(r3_states[k]) for k in range(90)]
        assert calls == list(range(1, 90)), (gate, calls[:10])
        if gate is None:
            assert any(r.detection for r in reports)
        else:
            assert all(r.status == "skipped-innovation-gate" for r in reports[1:])


def test_inflating_the_whole_goal_block(quadrotor, r3_states):
    settings = FilterSettings.from_scalars(quadrotor)
    memory = AdaptiveMemory(inflated_entries="goal", update_in_new_window=False)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=120, memory=memory, initial_theta=default_guess(quadrotor),
        filter_settings=settings,
    )  # fmt: skip
    goal = quadrotor.parameter_layout.goal_slice
    for k in range(60):
        report = estimator.update(r3_states[k])
        if report.detection:
            P = report.covariance
            prior = np.diag(settings.initial_covariance)[goal]
            assert np.all(np.diag(P)[goal] >= report.goal_inflation * prior / prior.max())
            assert np.all(P[goal, : goal.start] == 0.0)
            return
    pytest.fail("no detection")


@pytest.mark.parametrize(
    "goal_position_prior, entries, expected",
    [
        # A zero goal-position block: the identity (a switch still needs room).
        (0.0, "goal-position", [1.0, 1.0, 1.0]),
        # The whole goal block with certain positions: no position variance sets the units,
        # so the identity on the whole block.
        (0.0, "goal", [1.0] * 13),
        # The whole goal block: v is in the positions' units; the other entries keep their
        # ratio to them (P0 1e-4 against 0.01 on the positions).
        (0.01, "goal", [1.0, 1.0, 1.0] + [0.01] * 10),
    ],
)  # fmt: skip
def test_the_inflation_shape_is_in_the_goal_positions_units(
    quadrotor, goal_position_prior, entries, expected
):
    settings = FilterSettings.from_scalars(quadrotor, P0=1e-4, P0_goal_position=goal_position_prior)
    layout = quadrotor.parameter_layout
    positions = [layout.goal_slice.start + i for i in quadrotor.goal_position_indices]
    P0 = settings.initial_covariance
    assert np.all(np.diag(P0)[positions] == goal_position_prior)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=60, memory=AdaptiveMemory(inflated_entries=entries),
        initial_theta=default_guess(quadrotor), filter_settings=settings,
    )  # fmt: skip
    state = estimator.initial_state()
    inflated = estimator._inflated_goal(np.zeros_like(P0), state, 2.0)
    goal = np.arange(layout.goal_slice.start, layout.goal_slice.stop)
    chosen = positions if entries == "goal-position" else goal
    np.testing.assert_allclose(np.diag(inflated)[chosen], 2.0 * np.array(expected), rtol=1e-12)
    others = np.setdiff1d(np.arange(P0.shape[0]), chosen)
    assert np.all(np.diag(inflated)[others] == 0.0)


def test_a_scenario_with_the_old_goal_inflation_key_is_told_what_it_became():
    with pytest.raises(ScenarioError, match="goal_inflation: renamed goal_variance, which is an absolute"):
        reference_scenario("r4").with_overrides(memory={"adaptive": {"goal_inflation": 1000.0}})


def test_a_model_without_goal_positions_needs_the_whole_goal_block_inflated():
    from pydrake.examples import AcrobotPlant

    from oip_drake.models import from_drake_system

    model = from_drake_system(
        AcrobotPlant(), name="acrobot-no-positions", parameters={"m1": (0, 0)}, goal_state_indices=(0, 1),
        final_blocks={"w_q": ((0, 1), 10.0)}, position_state_indices=(),
    )  # fmt: skip
    assert model.goal_position_indices == ()
    settings = FilterSettings.from_scalars(model, P0=1e-4, P0_goal_position=None)
    arguments = dict(
        dt=0.05, horizon=20, initial_theta=np.ones(model.parameter_size), filter_settings=settings
    )
    with pytest.raises(ValueError, match="inflated_entries='goal'"):
        ShiftingHorizonEstimator(model, memory="adaptive", **arguments)
    estimator = ShiftingHorizonEstimator(model, memory=AdaptiveMemory(inflated_entries="goal"), **arguments)
    goal = model.parameter_layout.goal_slice
    inflated = estimator._inflated_goal(np.zeros((model.parameter_size,) * 2), estimator.initial_state(), 0.5)
    np.testing.assert_allclose(np.diag(inflated)[goal], 0.5)
    assert np.all(np.delete(np.diag(inflated), np.arange(goal.start, goal.stop)) == 0.0)
