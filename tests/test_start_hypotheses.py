"""Start-state hypotheses: the quadrotor's half turns, compared by the likelihood of the innovations."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import default_guess

from oip_drake.diagrams import simulate
from oip_drake.ekf import kalman_update
from oip_drake.estimator import (
    HYPOTHESIS_LOG_LIKELIHOOD_MARGIN,
    FilterSettings,
    ShiftingHorizonEstimator,
    UpdateReport,
    _log_likelihood,
)
from oip_drake.experiments.base import TrialSpec
from oip_drake.experiments.registry import get_experiment
from oip_drake.models.quadrotor import Quadrotor, quaternion_product, rotation_matrix
from oip_drake.ocp import NewtonOCPSolver


def _observed_start(rng):
    x = np.zeros(13)
    x[3:6] = rng.normal(0.0, 0.5, 3)
    quaternion = rng.normal(0.0, 1.0, 4)
    x[6:10] = 1.7 * quaternion / np.linalg.norm(quaternion)  # a noisy observation: not unit norm
    return x


def test_the_quadrotor_offers_the_three_half_turns_only_for_a_measured_and_very_noisy_attitude(quadrotor):
    x = _observed_start(np.random.default_rng(3))
    measured = np.ones(13, dtype=bool)
    wide = 0.25 * np.eye(13)
    turned = quadrotor.start_state_hypotheses(x, wide, measured)
    assert len(turned) == 3
    rotation = rotation_matrix(x[6:10] / np.linalg.norm(x[6:10]))
    for axis, other in enumerate(turned):
        np.testing.assert_array_equal(np.delete(other, range(6, 10)), np.delete(x, range(6, 10)))
        q = other[6:10]
        assert abs(np.linalg.norm(q) - np.linalg.norm(x[6:10])) < 1e-12
        assert abs(q @ x[6:10]) < 1e-12  # a half turn: orthogonal quaternions
        # A half turn about body axis ``axis``: R(q (x) e) = R(q) diag(+-1) with +1 on that axis.
        flip = -np.ones(3)
        flip[axis] = 1.0
        np.testing.assert_allclose(rotation_matrix(q / np.linalg.norm(q)), rotation * flip, atol=1e-12)
    threshold = Quadrotor.HALF_TURN_VARIANCE
    assert quadrotor.start_state_hypotheses(x, 0.99 * threshold * np.eye(13), measured) == []
    assert len(quadrotor.start_state_hypotheses(x, threshold * np.eye(13), measured)) == 3
    unmeasured_attitude = measured.copy()
    unmeasured_attitude[7] = False
    assert quadrotor.start_state_hypotheses(x, wide, unmeasured_attitude) == []


def test_the_hamilton_product_matches_the_composition_of_rotations():
    rng = np.random.default_rng(0)
    p, q = rng.normal(size=4), rng.normal(size=4)
    p, q = p / np.linalg.norm(p), q / np.linalg.norm(q)
    np.testing.assert_allclose(
        rotation_matrix(quaternion_product(p, q)), rotation_matrix(p) @ rotation_matrix(q), atol=1e-12
    )


def test_the_log_likelihood_is_the_gaussian_density_of_the_innovation():
    rng = np.random.default_rng(1)
    C = rng.normal(size=(3, 4))
    S = C @ C.T + 0.3 * np.eye(3)
    e = rng.normal(size=3)
    update = kalman_update(np.zeros(4), np.eye(4), C, e, 0.3 * np.eye(3))
    expected = -0.5 * e @ np.linalg.solve(S, e) - 0.5 * np.log(np.linalg.det(2 * np.pi * S))
    assert abs(_log_likelihood(update) - expected) < 1e-12


def _noisy_estimator(model, steps, start_state="estimated"):
    settings = replace(FilterSettings.from_noise(model, 0.5), start_hypothesis_steps=steps)
    return ShiftingHorizonEstimator(
        model, dt=0.15, horizon=25, memory=None, initial_theta=default_guess(model),
        filter_settings=settings, start_state=start_state,
    )  # fmt: skip


def test_the_most_likely_hypothesis_is_reported_and_the_comparison_ends_after_its_steps(quadrotor, r2_states):
    observations = r2_states[:25] + np.random.default_rng(11).normal(0.0, 0.5, (25, 13))
    observations[2] = np.nan  # a step without an update keeps every hypothesis
    estimator = _noisy_estimator(quadrotor, steps=3)
    state = estimator.initial_state()
    counts, rivals = [], []
    for k in range(8):
        state, report = estimator.advance(state, observations[k])
        counts.append(report.start_hypotheses)
        rivals.append(len(state.rivals))
        if state.rivals:
            gaps = [state.log_likelihood - rival.log_likelihood for rival in state.rivals]
            assert all(0 <= gap <= HYPOTHESIS_LOG_LIKELIHOOD_MARGIN for gap in gaps), gaps
            assert all(rival.step == state.step and not rival.rivals for rival in state.rivals)
            # Each hypothesis keeps its own start state: four different attitudes.
            attitudes = [state.start_estimate[6:10]] + [rival.start_estimate[6:10] for rival in state.rivals]
            assert max(abs(a @ b) for i, a in enumerate(attitudes) for b in attitudes[i + 1 :]) < 0.9
        expected = "skipped-non-finite-observation" if k == 2 else "initial" if k == 0 else "updated"
        assert report.status == expected, (k, report.status)
    assert counts == [1, 4, 4, 4, 1, 1, 1, 1]
    assert rivals[1] == rivals[2] and rivals[3:] == [0] * 5
    assert not state.rivals and state.log_likelihood == 0.0 and state.hypothesis_steps == 0

    # The same run again gives bit-identical estimates (the comparison is deterministic).
    again = estimator.initial_state()
    for k in range(8):
        again, _ = estimator.advance(again, observations[k])
    np.testing.assert_array_equal(again.theta, state.theta)
    np.testing.assert_array_equal(again.start_estimate, state.start_estimate)


def test_the_comparison_rule_keeps_the_most_likely_and_drops_skipped_and_unlikely_hypotheses(
    quadrotor, monkeypatch
):
    """The rule of one comparison step on scripted updates: (log-likelihood gained, status) per
    member -> which member is reported and which are kept as rivals."""
    estimator = _noisy_estimator(quadrotor, steps=4)
    script = {}

    def scripted_advance(member, observation, detecting, comparing=False):
        gain, status = script[member.step]
        new = replace(member, step=member.step + 1, log_likelihood=member.log_likelihood + gain)
        return new, UpdateReport(
            step=new.step, status=status, theta=new.theta, covariance=new.covariance, goal=None
        )

    monkeypatch.setattr(estimator, "_advance", scripted_advance)
    base = estimator.initial_state()
    members = tuple(replace(base, step=i) for i in range(4))  # the step tells the script's row
    margin = HYPOTHESIS_LOG_LIKELIHOOD_MARGIN

    def compare(rows, hypothesis_steps=0):
        script.clear()
        script.update(dict(enumerate(rows)))
        first = replace(members[0], hypothesis_steps=hypothesis_steps)
        state, report = estimator._compared((first, *members[1:]), np.zeros(13))
        return state.step - 1, sorted(rival.step - 1 for rival in state.rivals), state, report

    updated, skipped = "updated", "skipped-solver-failure"
    best, rivals, _, report = compare(
        [(-3.0, updated), (-1.0, updated), (-1.0 - margin - 0.1, updated), (-2.0, updated)]
    )
    assert (best, rivals, report.start_hypotheses) == (1, [0, 3], 4)
    best, rivals, _, _ = compare([(-3.0, updated), (0.0, skipped), (-2.0, updated), (-9.0, skipped)])
    assert (best, rivals) == (2, [0])
    gated = "skipped-innovation-gate"
    best, rivals, _, _ = compare([(0.0, gated)] * 4)  # no update: all kept, the first reported
    assert (best, rivals) == (0, [1, 2, 3])
    best, rivals, state, report = compare([(0.0, skipped)] * 4)  # every solve failed: it ends
    assert (best, rivals, state.hypothesis_steps, report.start_hypotheses) == (0, [], 0, 4)
    best, rivals, state, _ = compare([(-3.0, updated), (-1.0, updated), (-2.0, updated), (-2.0, updated)], 3)
    assert (best, rivals, state.log_likelihood, state.hypothesis_steps) == (1, [], 0.0, 0)  # the last step


@pytest.mark.parametrize("steps, start_state", [(0, "estimated"), (3, "observed")])
def test_no_hypotheses_when_turned_off_or_with_the_observed_start(quadrotor, r2_states, steps, start_state):
    observations = r2_states[:25] + np.random.default_rng(11).normal(0.0, 0.5, (25, 13))
    estimator = _noisy_estimator(quadrotor, steps, start_state)
    state = estimator.initial_state()
    for k in range(4):
        state, report = estimator.advance(state, observations[k])
        assert report.start_hypotheses == 1 and not state.rivals


@pytest.mark.parametrize("bad", [-1, 1.5, True, "10"])
def test_bad_hypothesis_step_counts_are_rejected(quadrotor, bad):
    settings = replace(FilterSettings.from_noise(quadrotor, 0.5), start_hypothesis_steps=bad)
    with pytest.raises(ValueError, match="start_hypothesis_steps"):
        ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=20, memory=None, initial_theta=default_guess(quadrotor),
            filter_settings=settings,
        )  # fmt: skip


def test_a_noise_study_trial_that_diverged_from_a_flipped_first_attitude_now_finds_the_goal(monkeypatch):
    """Trial 58 of the noise study at normal noise 0.5 (full horizon): its first observation's
    normalised quaternion is 161 degrees from the true attitude. Measured: without hypotheses
    err3 passes 2000 and ends at 1950 with 44 updates skipped; with them it ends at 0.096."""
    scenario = get_experiment("noise").scenario(TrialSpec("noise", "normal-0.5/ocil", 58, 0))
    with_hypotheses = simulate(scenario)
    errors = np.asarray(with_hypotheses.goal_position_error, dtype=float)
    assert errors[-1] < 1.0, errors[-1]
    assert all(status == "updated" for status in with_hypotheses.status[1:])
    # The Drake system's status output carries the hypotheses run: four at the first update.
    counts = list(with_hypotheses.start_hypotheses)
    assert counts[:2] == [1, 4] and set(counts[11:]) == {1} and max(counts) == 4
    monkeypatch.setattr(Quadrotor, "start_state_hypotheses", lambda self, x, covariance, measured: [])
    without = np.asarray(simulate(scenario).goal_position_error, dtype=float)
    assert np.nanmax(without) > 1000.0, np.nanmax(without)


def _flipped_observations(r2_states, seed=5):
    """R2 with normal noise 0.5, the first observation's attitude turned half a turn about x
    (q (x) i): the observed start is 180 degrees off and a hypothesis is the truth."""
    observations = r2_states[:25] + np.random.default_rng(seed).normal(0.0, 0.5, (25, 13))
    observations[0, 6:10] = quaternion_product(r2_states[0, 6:10], [0.0, 1.0, 0.0, 0.0])
    observations[0, 6:10] += np.random.default_rng(seed + 1).normal(0.0, 0.1, 4)
    return observations


class _FailingSolves:
    """Makes every OCP solve raise LinAlgError (a skipped update) while ``on`` is set."""

    def __init__(self, monkeypatch):
        self.on = False
        self.starts = []
        original = NewtonOCPSolver.solve

        def solve(solver, theta, initial_state, *args, **kwargs):
            if self.on:
                raise np.linalg.LinAlgError("forced failure")
            self.starts.append(np.array(initial_state))
            return original(solver, theta, initial_state, *args, **kwargs)

        monkeypatch.setattr(NewtonOCPSolver, "solve", solve)


def test_gated_updates_add_no_likelihood_and_keep_every_hypothesis(quadrotor, r2_states):
    settings = replace(FilterSettings.from_noise(quadrotor, 0.5), start_hypothesis_steps=3)
    estimator = ShiftingHorizonEstimator(
        quadrotor, dt=0.15, horizon=25, memory=None, initial_theta=default_guess(quadrotor),
        filter_settings=settings, innovation_gate=1e-9,
    )  # fmt: skip
    state = estimator.initial_state()
    observations = _flipped_observations(r2_states)
    for k in range(3):
        state, report = estimator.advance(state, observations[k])
        if k:
            assert report.status == "skipped-innovation-gate" and report.start_hypotheses == 4
            assert len(state.rivals) == 3
            assert state.log_likelihood == 0.0 and all(rival.log_likelihood == 0.0 for rival in state.rivals)


def test_a_step_where_every_hypothesis_failed_ends_the_comparison(quadrotor, r2_states, monkeypatch):
    """With the fixed window of OCIL and with a shifting window that moved during the comparison:
    the comparison ends with the hypothesis reported so far (no copies of one filter run on),
    and later failures start no new comparison."""
    for memory, fail_at in ((None, (1,)), (2, (3, 9, 10))):
        failing = _FailingSolves(monkeypatch)
        settings = FilterSettings.from_noise(quadrotor, 0.5)
        estimator = ShiftingHorizonEstimator(
            quadrotor, dt=0.15, horizon=25, memory=memory, initial_theta=default_guess(quadrotor),
            filter_settings=settings,
        )  # fmt: skip
        observations = _flipped_observations(r2_states)
        state = estimator.initial_state()
        counts = []
        for k in range(16):
            failing.on = k in fail_at
            failing.starts.clear()
            state, report = estimator.advance(state, observations[k])
            counts.append(report.start_hypotheses)
            if k == fail_at[0] - 1 and k >= 1:
                assert state.rivals, "the failure comes while hypotheses are compared"
            if k == fail_at[0]:
                assert report.status == "skipped-solver-failure" and not state.rivals, (memory, k)
            if k == fail_at[0] + 1 and memory is None:
                # Re-anchored at the start it was anchored at: the observed one.
                np.testing.assert_allclose(
                    failing.starts[0], estimator.model.normalised_state(observations[0])
                )
        first_failure = fail_at[0]
        assert counts[1] == 4 and set(counts[first_failure + 1 :]) == {1}, (memory, counts)


def test_a_failed_solve_after_the_comparison_re_anchors_at_the_kept_hypothesis(
    quadrotor, r2_states, monkeypatch
):
    """OCIL (window fixed at 0): the failure rule re-anchors xi; it must not go back to the
    observed attitude that the comparison rejected."""
    failing = _FailingSolves(monkeypatch)
    estimator = _noisy_estimator(quadrotor, steps=3)
    observations = _flipped_observations(r2_states)
    state = estimator.initial_state()
    for k in range(5):
        state, report = estimator.advance(state, observations[k])
    assert not state.rivals and state.anchor_window == 0
    observed = estimator.model.normalised_state(observations[0])[6:10]
    kept = estimator.model.normalised_state(state.start_anchor)[6:10]
    assert abs(kept @ observed) < 1e-9, "the comparison kept a half turn"
    failing.on = True
    state, report = estimator.advance(state, observations[5])
    assert report.status == "skipped-solver-failure"
    failing.on = False
    failing.starts.clear()
    state, report = estimator.advance(state, observations[6])
    assert report.status == "updated" and report.start_hypotheses == 1
    np.testing.assert_allclose(
        failing.starts[0], estimator.model.normalised_state(state.start_anchor), atol=0
    )


def test_a_hypothesis_whose_solve_fails_at_a_missing_observation_is_dropped(
    quadrotor, r2_states, monkeypatch
):
    """At a missing observation each hypothesis solves its window only to move its xi; one whose
    solve (here its PDP) fails is a failed solve and is dropped, and the others move with the
    window."""
    import oip_drake.estimator as estimator_module
    from oip_drake.pdp import PDPError

    T = 12
    observations = r2_states[:T] + np.random.default_rng(11).normal(0.0, 0.5, (T, 13))
    observations[3] = np.nan
    settings = replace(FilterSettings.from_noise(quadrotor, 0.5), start_hypothesis_steps=6)
    estimator = ShiftingHorizonEstimator(
        quadrotor,
        dt=0.15,
        horizon=T,
        memory=3,
        initial_theta=default_guess(quadrotor),
        filter_settings=settings,
    )
    original = estimator_module.solution_sensitivity
    failing = {}

    def sensitivity(derivatives, solution, theta, **options):
        if "start" in failing and np.array_equal(solution.states[0], failing["start"]):
            raise PDPError("scripted failure")
        return original(derivatives, solution, theta, **options)

    monkeypatch.setattr(estimator_module, "solution_sensitivity", sensitivity)
    state = estimator.initial_state()
    for k in range(3):
        state, report = estimator.advance(state, observations[k])
    running = 1 + len(state.rivals)
    assert running >= 3 and {member.start_window for member in (state, *state.rivals)} == {0}
    doomed = state.rivals[0]
    failing["start"] = doomed.start_estimate
    state, report = estimator.advance(state, observations[3])
    assert report.status == "skipped-non-finite-observation" and report.start_hypotheses == running
    members = (state, *state.rivals)
    assert len(members) == running - 1
    assert all(not np.array_equal(member.start_estimate, doomed.start_estimate) for member in members)
    assert {member.start_window for member in members} == {1}  # each xi moved with the window
