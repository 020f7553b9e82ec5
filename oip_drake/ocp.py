"""Solvers of the agent's finite-horizon optimal control problem (OCP).

    minimise  sum_{k=0}^{N-1} l(x_k, u_k; theta) + h(x_N; theta)
    subject to x_{k+1} = F(x_k, u_k; theta), x_0 given.

:class:`NewtonOCPSolver` is the default: a multiple-shooting Newton method. The states are
decision variables next to the inputs, so the iterate may violate the dynamics by the gaps
f_k = F(x_k, u_k) - x_{k+1}; this lets a solve start from any state trajectory (the shifted
previous solution, observed states, a straight line), not only from a rollout. Each iteration

1. evaluates the costates (lambda_N = h_x, lambda_k = l_x + F' lambda_{k+1}) and the exact
   Hessians of the Lagrangian (the lambda' F_xx terms included: Gauss-Newton alone does not
   converge on the quadrotor at long horizons);
2. solves the Newton step's LQ problem, gaps included, with the one Riccati recursion of
   :mod:`oip_drake.riccati` (action-value function, policy and value function per stage);
3. rolls the new policy out nonlinearly with step size alpha while closing the gaps to
   (1 - alpha) f_k (the forward pass of feasibility-driven DDP), so alpha = 1 gives a feasible
   trajectory;
4. accepts alpha when the LQ model predicts the trial's cost change well enough: an Armijo test
   where it predicts a decrease, at most twice the predicted increase where closing the gaps
   raises the cost (the acceptance rule of feasibility-driven DDP).

It stops when both the backward pass's control gradient max |Q_u| (the gradient in u_k with the
later inputs following the step's feedback policy; it vanishes exactly where the reduced gradient
dJ/du = l_u + G' lambda does) and the gaps are below tolerance.
At the solution one more backward pass, with the parameter directions as extra right-hand-side
columns, gives the feedback gains and PDP's derivative data (:mod:`oip_drake.pdp`) at once.

:class:`~oip_drake.ocp_program.MathematicalProgramOCPSolver` states the same OCP as a Drake
``MathematicalProgram`` (SNOPT or IPOPT) for cross-checks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from oip_drake.derivatives import ModelDerivatives, StageFirstOrder, derivatives_for
from oip_drake.model import ControlModel
from oip_drake.pdp import PDPError, SolutionPass, parameter_columns, solution_pass
from oip_drake.riccati import LQPolicy, backward_pass, forward_pass, stage_problem
from oip_drake.validation import finite_vector, is_real, positive_number

#: How cold solves guess the state trajectory: "line" interpolates linearly from the initial
#: state to the goal state of theta (when the goal is a whole state; else "hold"), "hold" repeats
#: the initial state (both infeasible guesses that multiple shooting closes), "rollout" simulates
#: the initial controls. Measured on the bench's cold solves (iterations, hold -> line): noisy
#: starts 27 -> 23 (sigma 0.2) and 29 -> 13 (0.5); hover, zero and double thrust 4-5 either way;
#: R3's OCP at k = 105 166 -> 573 (without the short-step rule; the estimator's theta there
#: moved in its last digits when the estimator's cold solves changed, and 247 became 573).
COLD_STATE_GUESSES = ("line", "hold", "rollout")

#: After a full step from an iterate whose gradient was below this, the next iterate is most
#: likely converged (quadratic convergence), so its backward pass carries PDP's columns.
_SPECULATION_GRADIENT = 1e-4


@dataclass(frozen=True)
class NewtonOptions:
    """Settings of :class:`NewtonOCPSolver`; checked when made (a ValueError names the field).

    Args:
        gradient_tolerance: converged when max_k |Q_u,k| is below this ... (the backward pass's
            gradient of the cost in u_k when the later inputs follow the feedback policy, the
            closed-loop gradient; zero exactly where the reduced gradient dJ/du_k is, but not
            equal to it elsewhere: measured on cold quadrotor solves at N = 100, dJ/du up to
            5e-7 where max |Q_u| had fallen to 2.7e-10, up to 1e-9 at N = 30. The reduced
            gradient's adjoint recursion amplifies rounding on stiff dynamics, Q_u does not.)
            The tolerance is absolute: with costs of order 1e9 (weights scaled by 1e8) rounding
            keeps the gradient near 1e-8, so scale it with the cost.
        feasibility_tolerance: ... and every dynamics gap max_k |F(x_k, u_k) - x_{k+1}| is below this.
        max_iterations: the cap on Newton iterations of a cold solve.
        warm_max_iterations: the cap when the solve is warm-started (``initial_states`` or
            ``initial_policy`` given); None: the same as ``max_iterations``. A warm start that
            needs many iterations is usually a lost cause.
        armijo: the Armijo sufficient-decrease constant, in (0, 0.5).
        step_sizes: the line search's step factors, tried in order.
        initial_regularisation: added to the Hessian's diagonal when some Q_uu is not positive
            definite or no step is accepted; it starts here ...
        regularisation_growth: ... grows by this factor ...
        max_regularisation: ... up to this, where the solve gives up.
        max_exact_regularisation: beyond this regularisation the exact-Hessian step gives way to
            Gauss-Newton.
        cold_state_guess: the state guess of a cold solve, one of :data:`COLD_STATE_GUESSES`.
        short_step: an accepted step shorter than this (step size below it) raises the
            regularisation for the next iteration instead of lowering it, as a
            Levenberg-Marquardt trust region would; 0 turns the rule off. Measured on the bench's
            cold solves (iterations, 0 -> 0.2): R3's OCP at k = 105 573 -> 18 (Gauss-Newton
            steps of size 0.001 otherwise crawl along a stiff valley), noisy starts 23 -> 20
            (sigma 0.2) and 13 -> 13 (0.5), hover, zero and double thrust unchanged (4-5).
        short_step_max_regularisation: the short-step rule raises the regularisation at most to
            this (a finite number >= ``initial_regularisation``); a short step accepted at a
            regularisation at or above it (the line search may have needed more) sets it back to
            0: damping has not lengthened the steps, so the next iteration tries the undamped
            step again. Measured on three noisy first solves of the noise study (OCIL, T = 80;
            trials 43 and 63 at normal 0.5, 31 at uniform 1.0), from both cold state guesses:
            without the ceiling the regularisation rose to 1e50, every step shrank to 0.001 and
            5 of the 6 solves stopped with no descent step after 24-57 iterations (trial 63's
            line guess converged in 87); a ceiling of 1 without the reset made trial 63 fail
            from both guesses; with both, all 6 converge (29-259 iterations, the line guess
            36-78). Ceilings of 0.1 and 0.01 with the reset also converge but take R3's OCP at
            k = 105 from 18 iterations to 30 and 43. The bench's other cold solves never reach
            the ceiling.
    """

    gradient_tolerance: float = 1e-9
    feasibility_tolerance: float = 1e-9
    max_iterations: int = 100
    warm_max_iterations: int | None = None
    armijo: float = 1e-4
    step_sizes: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01, 1e-3)
    initial_regularisation: float = 1e-6
    regularisation_growth: float = 10.0
    max_regularisation: float = 1e10
    max_exact_regularisation: float = 0.0
    cold_state_guess: str = "line"
    short_step: float = 0.2
    short_step_max_regularisation: float = 1.0

    def __post_init__(self) -> None:
        for name in ("gradient_tolerance", "feasibility_tolerance"):
            value = getattr(self, name)
            _require(is_real(value) and value > 0, name, "a positive number", value)
        _require(
            isinstance(self.max_iterations, int) and self.max_iterations >= 1,
            "max_iterations", "an integer >= 1", self.max_iterations,
        )  # fmt: skip
        _require(
            self.warm_max_iterations is None
            or (isinstance(self.warm_max_iterations, int) and self.warm_max_iterations >= 1),
            "warm_max_iterations", "None or an integer >= 1", self.warm_max_iterations,
        )  # fmt: skip
        _require(0 < self.armijo < 0.5, "armijo", "a number in (0, 0.5)", self.armijo)
        # A growth <= 1 or a zero start would never reach the caps: the solve would not end.
        _require(
            is_real(self.initial_regularisation) and 0 < self.initial_regularisation < math.inf,
            "initial_regularisation", "a finite number > 0", self.initial_regularisation,
        )  # fmt: skip
        _require(
            is_real(self.regularisation_growth) and 1 < self.regularisation_growth < math.inf,
            "regularisation_growth", "a finite number > 1", self.regularisation_growth,
        )  # fmt: skip
        _require(
            is_real(self.max_regularisation)
            and self.initial_regularisation <= self.max_regularisation < math.inf,
            "max_regularisation", "a finite number >= initial_regularisation", self.max_regularisation,
        )  # fmt: skip
        _require(
            is_real(self.max_exact_regularisation) and 0 <= self.max_exact_regularisation < math.inf,
            "max_exact_regularisation", "a finite number >= 0", self.max_exact_regularisation,
        )  # fmt: skip
        _require(
            len(self.step_sizes) > 0 and all(0 < a <= 1 for a in self.step_sizes),
            "step_sizes", "a non-empty sequence of numbers in (0, 1]", self.step_sizes,
        )  # fmt: skip
        _require(
            self.cold_state_guess in COLD_STATE_GUESSES,
            "cold_state_guess", f"one of {COLD_STATE_GUESSES}", self.cold_state_guess,
        )  # fmt: skip
        _require(
            is_real(self.short_step) and 0 <= self.short_step <= 1,
            "short_step", "a number in [0, 1]", self.short_step,
        )  # fmt: skip
        ceiling = self.short_step_max_regularisation
        _require(
            is_real(ceiling) and math.isfinite(ceiling) and ceiling >= self.initial_regularisation,
            "short_step_max_regularisation", "a finite number >= initial_regularisation", ceiling,
        )  # fmt: skip


@dataclass
class Policy:
    """A feedback policy over N stages: u_k = controls[k] + gains[k] (x_k - states[k]); a solve
    warm-started from it rolls it out in closed loop.

    Args:
        controls: (N, m) the reference inputs.
        states: (N, n) the reference state at the start of each stage.
        gains: (N, m, n) the feedback gains.
    """

    controls: np.ndarray
    states: np.ndarray
    gains: np.ndarray

    def shifted(self, offset: int) -> Policy:
        """The same policy with its first ``offset`` stages dropped."""
        return Policy(self.controls[offset:], self.states[offset:], self.gains[offset:])


@dataclass
class OCPSolution:
    """The solution of one OCP over N stages (the best iterate when not converged).

    Args:
        states: (N + 1, n) x_0 .. x_N.
        controls: (N, m) u_0 .. u_{N-1}.
        costates: (N + 1, n) lambda_0 .. lambda_N.
        feedback_gains: (N, m, n) the gains K_k of u = u_k + K_k (x - x_k): of the Riccati pass
            at the solution when converged, else of the last Newton step.
        cost: the total cost J.
        iterations: the Newton iterations taken.
        converged: whether the gradient and feasibility tolerances were met.
        gradient_norm: the gradient measure of the convergence test at the returned iterate:
            for :class:`NewtonOCPSolver` max_k |Q_u,k| of its backward pass there (see
            ``NewtonOptions.gradient_tolerance``; inf when that pass failed, e.g. a Q_uu not
            positive definite), for :class:`~oip_drake.ocp_program.MathematicalProgramOCPSolver`
            the reduced gradient max_k |dJ/du_k|.
        message: why the solve stopped short, or a note on a converged solve ("" when none).
        first_order: the stage derivatives at the returned iterate (PDP reuses them), or None.
        gap_norm: max_k |F(x_k, u_k) - x_{k+1}| at the returned iterate.
        solution_pass: the Riccati pass at the solution (gains and, when requested, PDP's
            parameter columns), or None.
    """

    states: np.ndarray
    controls: np.ndarray
    costates: np.ndarray
    feedback_gains: np.ndarray
    cost: float
    iterations: int
    converged: bool
    gradient_norm: float
    message: str = ""
    first_order: StageFirstOrder | None = field(default=None, repr=False)
    gap_norm: float = 0.0
    solution_pass: SolutionPass | None = field(default=None, repr=False)

    @property
    def horizon(self) -> int:
        """N, the number of stages."""
        return self.controls.shape[0]

    def policy(self) -> Policy:
        """The solution as a feedback :class:`Policy` around its states and controls (to warm-start
        a later solve)."""
        return Policy(self.controls, self.states[:-1], self.feedback_gains)


def adjoint_costates(first_order: StageFirstOrder, final_gradient: np.ndarray) -> np.ndarray:
    """lambda_N = h_x, lambda_k = l_x + F' lambda_{k+1}: the costates at times 0 .. N (N + 1, n).

    Args:
        first_order: the stage derivatives (l_x and F = dF/dx per stage) along a trajectory.
        final_gradient: h_x, the final cost's gradient at x_N.
    """
    horizon = first_order.F.shape[0]
    costates = np.empty((horizon + 1, final_gradient.shape[0]))
    costates[horizon] = final_gradient
    F, l_x = first_order.F, first_order.l_x
    for k in range(horizon - 1, -1, -1):
        costates[k] = l_x[k] + costates[k + 1].dot(F[k])
    return costates


def reduced_gradient(first_order: StageFirstOrder, costates: np.ndarray) -> np.ndarray:
    """dJ/du_k = l_u + G' lambda_{k+1} (N, m): the first-order optimality measure of the OCP.

    Args:
        first_order: the stage derivatives (l_u and G = dF/du per stage) along a trajectory.
        costates: (N + 1, n) the costates along it (:func:`adjoint_costates`).
    """
    return first_order.l_u + np.einsum("kij,ki->kj", first_order.G, costates[1:])


@dataclass
class _Iterate:
    """A multiple-shooting iterate: states, inputs, gaps f_k = F(x_k, u_k) - x_{k+1}, cost."""

    states: np.ndarray  # (N + 1, n)
    controls: np.ndarray  # (N, m)
    gaps: np.ndarray | None  # (N, n); None: not yet evaluated
    cost: float


@dataclass
class _Step:
    """An accepted step: the new iterate and what the line search settled on."""

    iterate: _Iterate
    gains: np.ndarray
    step_size: float
    regularisation: float
    multipliers: np.ndarray


class NewtonOCPSolver:
    """Multiple-shooting Newton solver of the OCP (exact-Hessian, gap-closing DDP) for one model and dt.

    Args:
        model: the agent's control model.
        dt: the sample period (s).
        options: solver settings (default :class:`NewtonOptions`).
    """

    def __init__(self, model: ControlModel, dt: float, options: NewtonOptions | None = None):
        if not isinstance(model, ControlModel):
            raise TypeError(f"model: expected a ControlModel, got {type(model).__name__}")
        if options is not None and not isinstance(options, NewtonOptions):
            raise TypeError(f"options: expected NewtonOptions, got {type(options).__name__}")
        self.model = model
        self.dt = positive_number(dt, "dt")
        self.options = options or NewtonOptions()
        self.derivatives: ModelDerivatives = derivatives_for(model, self.dt)

    # --- public -----------------------------------------------------------------------------

    def solve(
        self,
        theta: np.ndarray,
        initial_state: np.ndarray,
        horizon: int,
        initial_controls: np.ndarray | None = None,
        initial_policy: Policy | None = None,
        initial_states: np.ndarray | None = None,
        parameter_sensitivity: bool = False,
        initial_costates: np.ndarray | None = None,
    ) -> OCPSolution:
        """Solves the OCP with parameters ``theta`` from ``initial_state`` over ``horizon`` stages.

        The initial guess, in order of precedence:

        * ``initial_policy``: rolled out in closed loop from ``initial_state`` (a feasible start);
        * ``initial_states`` (N + 1, n) with ``initial_controls`` (N, m): taken as they are, not
          rolled out, so they need not satisfy the dynamics; the first state is replaced by
          ``initial_state``;
        * ``initial_controls`` alone, else the model's nominal input, with the state guess of
          ``options.cold_state_guess``.

        ``initial_costates`` (N + 1, n) are the multipliers of the first Hessian (e.g. the
        previous solution's costates, shifted); default: the adjoint costates of the guess.
        ``parameter_sensitivity`` adds PDP's parameter columns to the Riccati pass at the
        solution (see :func:`oip_drake.pdp.solution_sensitivity`). Returns the best iterate;
        ``converged`` says whether the gradient and feasibility tests were met.
        """
        model = self.model
        theta = finite_vector(theta, model.parameter_size, "theta")
        x0 = finite_vector(initial_state, model.state_size, "initial_state")
        if not (isinstance(horizon, (int, np.integer)) and not isinstance(horizon, bool) and horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
        horizon = int(horizon)
        # Trial rollouts may overflow; they are rejected as non-finite, so numpy's warnings are noise.
        with np.errstate(over="ignore", invalid="ignore"):
            iterate = self._initial_iterate(
                theta, x0, horizon, initial_controls, initial_policy, initial_states
            )
            options = self.options
            cap = options.max_iterations
            warm = initial_policy is not None or initial_states is not None
            if warm and options.warm_max_iterations is not None:
                cap = options.warm_max_iterations
            multipliers = None
            if initial_costates is not None:
                multipliers = np.array(initial_costates, dtype=float)
                if multipliers.shape != (horizon + 1, model.state_size):
                    raise ValueError(
                        f"initial_costates: expected shape {(horizon + 1, model.state_size)}, "
                        f"got {multipliers.shape}"
                    )
                if not np.isfinite(multipliers).all():
                    raise ValueError("initial_costates: expected finite numbers")
            return self._newton(theta, iterate, cap, parameter_sensitivity, multipliers)

    def rollout(self, theta: np.ndarray, initial_state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The open-loop states (N + 1, n) from ``initial_state`` under ``controls`` (N, m), with
        the dynamics of ``theta``."""
        step = self.derivatives.step
        states = np.empty((controls.shape[0] + 1, initial_state.shape[0]))
        states[0] = initial_state
        for k in range(controls.shape[0]):
            states[k + 1] = step(states[k], controls[k], theta)
        return states

    def total_cost(self, theta: np.ndarray, states: np.ndarray, controls: np.ndarray) -> float:
        """The cost J of ``states`` (N + 1, n) and ``controls`` (N, m) under ``theta``: the running
        costs of the N stages plus the final cost."""
        running = self.derivatives.running_cost(states[:-1], controls, theta)
        return float(np.sum(running) + self.derivatives.final_cost(states[-1], theta))

    def gaps(self, theta: np.ndarray, states: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """The dynamics gaps F(x_k, u_k) - x_{k+1} (N, n) of ``states`` (N + 1, n) and ``controls``
        (N, m) under ``theta``."""
        step = self.derivatives.step
        gaps = np.empty((controls.shape[0], states.shape[1]))
        for k in range(controls.shape[0]):
            gaps[k] = step(states[k], controls[k], theta) - states[k + 1]
        return gaps

    # --- the initial guess ------------------------------------------------------------------

    def _initial_iterate(self, theta, x0, horizon, initial_controls, initial_policy, initial_states):
        n, m = self.model.state_size, self.model.input_size
        if initial_policy is not None:
            initial_policy = _checked_policy(initial_policy, horizon, n, m)
            states, controls = self._closed_loop(theta, x0, initial_policy)
            if np.all(np.isfinite(states)) and np.all(np.isfinite(controls)):
                return self._iterate(theta, states, controls, np.zeros((horizon, n)))
            initial_controls = initial_policy.controls
        if initial_controls is None:
            if initial_states is not None:
                raise ValueError("initial_states: expected initial_controls with it")
            initial_controls = np.tile(self.model.nominal_input(theta), (horizon, 1))
        controls = np.array(initial_controls, dtype=float)
        if controls.shape != (horizon, m):
            raise ValueError(f"initial_controls: expected shape {(horizon, m)}, got {controls.shape}")
        if not np.all(np.isfinite(controls)):
            raise ValueError("initial_controls: expected finite numbers")
        if initial_states is not None:
            states = np.array(initial_states, dtype=float)
            if states.shape != (horizon + 1, n):
                raise ValueError(f"initial_states: expected shape {(horizon + 1, n)}, got {states.shape}")
            if not np.all(np.isfinite(states)):
                raise ValueError("initial_states: expected finite numbers")
            states[0] = x0
        elif self.options.cold_state_guess == "line" and self.model.goal_size == n:
            goal = np.asarray(theta, dtype=float)[self.model.parameter_layout.goal_slice]
            fraction = np.linspace(0.0, 1.0, horizon + 1)[:, None]
            states = (1.0 - fraction) * x0 + fraction * goal
        elif self.options.cold_state_guess in ("line", "hold"):
            states = np.tile(x0, (horizon + 1, 1))
        else:
            states = self.rollout(theta, x0, controls)
            if not np.all(np.isfinite(states)):
                states = np.tile(x0, (horizon + 1, 1))
        # The gaps of a guess come from the first iteration's vectorised evaluation.
        return self._iterate(theta, states, controls, None)

    def _iterate(self, theta, states, controls, gaps) -> _Iterate:
        return _Iterate(states, controls, gaps, self.total_cost(theta, states, controls))

    def _closed_loop(self, theta, x0, policy: Policy):
        """Rolls out u_k = u_ref + K (x_k - x_ref)."""
        step = self.derivatives.step
        horizon = policy.controls.shape[0]
        states = np.empty((horizon + 1, x0.shape[0]))
        controls = np.empty_like(policy.controls)
        states[0] = x0
        for k in range(horizon):
            controls[k] = policy.controls[k] + policy.gains[k].dot(states[k] - policy.states[k])
            states[k + 1] = step(states[k], controls[k], theta)
        return states, controls

    # --- the Newton iteration ---------------------------------------------------------------

    def _newton(
        self, theta, iterate: _Iterate, max_iterations: int, parameter_sensitivity: bool, multipliers
    ) -> OCPSolution:
        """The Newton iteration from ``iterate``; ``multipliers`` (N + 1, n) estimate the costates.

        The multipliers of each Hessian come from the previous iteration's LQ solution (the value
        gradient s_k + S_k dx_k at the new iterate), not from an adjoint recursion along the
        iterate: with stiff dynamics (e.g. a tiny inertia) that recursion amplifies rounding by
        the open-loop Jacobians at every stage, while the Riccati values stay bounded.
        """
        options = self.options
        derivatives = self.derivatives
        n, m = self.model.state_size, self.model.input_size
        horizon = iterate.controls.shape[0]
        regularisation = 0.0
        iterations = 0
        message = "iteration limit reached"
        converged = False
        gains = np.zeros((horizon, m, n))
        speculate = False
        gradient_norm = float("inf")
        final_pass = None
        # The caller's multipliers (initial_costates) make the first Hessians; a guess that already
        # meets the tests is checked once more with its own costates, so that the gains and PDP's
        # data at the solution do not rest on the caller's estimate.
        given_multipliers = multipliers is not None
        while True:
            states, controls = iterate.states, iterate.controls
            first_order = derivatives.first_order(states[:-1], controls, theta)
            _, h_x, h_xx, h_xtheta = derivatives.final(states[-1], theta)
            if iterate.gaps is None:
                iterate.gaps = first_order.next_state - states[1:]
            if multipliers is None:
                multipliers = adjoint_costates(first_order, h_x)
                if not np.isfinite(multipliers).all():
                    multipliers = np.zeros_like(multipliers)
            gap_norm = float(np.max(np.abs(iterate.gaps))) if horizon else 0.0
            hessians = derivatives.hessians(states[:-1], controls, multipliers[1:], theta)
            # The parameter columns join this pass when it is likely the last one (the previous
            # full Newton step left a small gradient): then PDP costs no extra backward pass.
            columns = None
            if parameter_sensitivity and speculate:
                columns = parameter_columns(derivatives, states, controls, multipliers, theta, h_xtheta)
            problem = _newton_problem(first_order, hessians, iterate.gaps, h_x, h_xx, columns)
            policy = backward_pass(problem)
            if policy is not None:
                gradient_norm = float(np.max(np.abs(policy.control_gradient[:, :, 0])))
                if not (np.isfinite(gradient_norm) and np.isfinite(gap_norm)):
                    message = "non-finite gradient"
                    break
                if gradient_norm <= options.gradient_tolerance and gap_norm <= options.feasibility_tolerance:
                    if given_multipliers:
                        given_multipliers = False
                        multipliers = adjoint_costates(first_order, h_x)
                        if not np.isfinite(multipliers).all():
                            multipliers = policy.values[:, :, n]
                        continue
                    converged = True
                    message = "converged"
                    break
            if iterations >= max_iterations:
                break
            # The exact Newton step first, with at most a little regularisation; where the
            # Lagrangian Hessian is indefinite (far from the solution) or that step fails the
            # line search, a Gauss-Newton step (the Hessians of the costs alone, lambda = 0) with
            # growing regularisation. Measured on cold quadrotor solves: letting the exact step
            # grow its regularisation instead took 80-200 iterations where this takes 5-41.
            step = self._step(
                theta, iterate, first_order, problem, policy, regularisation, options.max_exact_regularisation
            )
            if step is None:
                zero = np.zeros_like(multipliers[1:])
                gauss_newton = derivatives.hessians(states[:-1], controls, zero, theta)
                gauss_problem = _newton_problem(first_order, gauss_newton, iterate.gaps, h_x, h_xx, None)
                step = self._step(
                    theta,
                    iterate,
                    first_order,
                    gauss_problem,
                    None,
                    regularisation,
                    options.max_regularisation,
                )
            if step is None:
                message = "no descent step found"
                break
            iterate, gains, multipliers = step.iterate, step.gains, step.multipliers
            iterations += 1
            given_multipliers = False  # the step's multipliers are the LQ solution's own
            speculate = step.step_size == 1.0 and gradient_norm <= _SPECULATION_GRADIENT
            regularisation = next_regularisation(step.step_size, step.regularisation, options)
        if policy is None:
            gradient_norm = float("inf")  # not known: the backward pass failed at this iterate
        costates = multipliers
        if converged:
            # The costates of the returned iterate by their definition (the adjoint recursion);
            # where that recursion overflows (stiff dynamics), the Riccati value gradients.
            costates = adjoint_costates(first_order, h_x)
            if not np.isfinite(costates).all():
                costates = policy.values[:, :, n]
            gains = policy.gains
            if columns is not None:
                final_pass = SolutionPass(
                    theta=np.array(theta, dtype=float),
                    dynamics=problem.dynamics,
                    gains=policy.gains,
                    parameter_feedforward=policy.feedforward[:, :, 1:],
                    parameter_forcing=columns[2],
                    value_hessian=policy.values[:, :, :n],
                    parameter_value_gradient=policy.values[:, :, n + 1 :],
                )
            elif parameter_sensitivity:
                try:
                    final_pass = solution_pass(
                        derivatives, states, controls, multipliers, theta, first_order, hessians=hessians
                    )
                except PDPError as error:
                    message = f"converged, but {error}"
            else:
                final_pass = SolutionPass(
                    np.array(theta, dtype=float),
                    problem.dynamics,
                    policy.gains,
                    value_hessian=policy.values[:, :, :n],
                )
        return OCPSolution(
            states=iterate.states,
            controls=iterate.controls,
            costates=costates,
            feedback_gains=gains,
            cost=iterate.cost,
            iterations=iterations,
            converged=converged,
            gradient_norm=gradient_norm,
            message=message,
            first_order=first_order,
            gap_norm=gap_norm,
            solution_pass=final_pass,
        )

    def _step(
        self, theta, iterate: _Iterate, first_order, problem, policy, regularisation: float, cap: float
    ) -> _Step | None:
        """One line-searched step; grows the regularisation up to ``cap``, else None.

        ``policy`` is the unregularised solution of ``problem`` when already computed.
        """
        gaps = iterate.gaps
        # The model of the cost change counts the gaps whenever there are any: the forward pass
        # closes even gaps below the feasibility tolerance, and near the solution their cost
        # change (~ costate x gap) dwarfs the feasible model's decrease. Ignoring them, the
        # line search accepted only 0.001 steps (R2-schedule warm solves stalled for 40
        # iterations at gaps of 7e-10, a step's cost +3.8e-9 against a predicted -1.7e-16) or
        # none at all.
        feasible = not gaps.size or not np.any(gaps)
        h_x = problem.final_linear[:, 0]
        n = gaps.shape[1]
        while True:
            if policy is None or regularisation:
                policy = backward_pass(problem, regularisation)
            if policy is not None:
                if feasible:
                    expected = _quadratic(*_feasible_model(policy))
                else:
                    expected = _GapModel(
                        problem, policy, first_order, h_x, exact_full_step=not regularisation
                    )
                accepted = self._line_search(theta, iterate, policy, expected)
                if accepted is not None:
                    trial, step_size = accepted
                    # The new multipliers: the LQ value gradient s_k + S_k dx_k at the new iterate.
                    values = policy.values
                    deviation = trial.states - iterate.states
                    multipliers = values[:, :, n] + np.einsum("kij,kj->ki", values[:, :, :n], deviation)
                    return _Step(trial, policy.gains, step_size, regularisation, multipliers)
            regularisation = _grown(regularisation, self.options)
            if regularisation > cap:
                return None

    def _line_search(self, theta, iterate: _Iterate, policy: LQPolicy, expected_change):
        """The first step size whose trial the LQ model predicts well enough.

        ``expected_change(alpha)`` is the model's cost change alpha slope + alpha^2 curvature / 2
        along the step (:func:`_feasible_model`, :class:`_GapModel`). Where it predicts
        a decrease, the trial must achieve a fraction (Armijo) of it. Where it predicts an
        increase, which happens while gaps are being closed, the trial may raise the cost by at
        most twice the prediction (the feasibility-driven acceptance of FDDP).
        """
        options = self.options
        cost = iterate.cost
        # Near the solution the decrease is below what the cost resolves in floating point;
        # then a step that does not raise the cost beyond rounding is accepted (the gradient
        # test, not the cost, decides convergence).
        resolution = 1e-13 * max(1.0, abs(cost))
        for step_size in options.step_sizes:
            trial = self._trial(theta, iterate, policy, step_size)
            if trial is None:
                continue
            change = trial.cost - cost
            expected = expected_change(step_size)
            if expected < 0:
                accepted = change <= options.armijo * expected or (
                    -expected <= resolution and change <= resolution
                )
            else:
                accepted = change <= 2.0 * expected + resolution
            if accepted:
                return trial, step_size
        return None

    def _trial(self, theta, iterate: _Iterate, policy: LQPolicy, step_size: float) -> _Iterate | None:
        """The forward pass: u = u_k + alpha k_k + K_k (x - x_k), gaps closed to (1 - alpha) f_k."""
        step = self.derivatives.step
        states, controls = iterate.states, iterate.controls
        new_states = np.empty_like(states)
        new_controls = controls + step_size * policy.feedforward[:, :, 0]
        new_gaps = (1.0 - step_size) * iterate.gaps
        gains = policy.gains
        new_states[0] = states[0]
        closing = step_size != 1.0  # a full step closes the gaps: subtracting zeros changes nothing
        deviation = np.empty(states.shape[1])
        correction = np.empty(controls.shape[1])
        dot, add, subtract = np.dot, np.add, np.subtract
        stages = zip(new_states[:-1], new_states[1:], states[:-1], new_controls, gains, new_gaps, strict=True)
        for x, x_next, x_old, u, K, gap in stages:
            subtract(x, x_old, out=deviation)
            dot(K, deviation, out=correction)
            add(u, correction, out=u)
            next_state = step(x, u, theta)
            if closing:
                subtract(next_state, gap, out=x_next)
            else:
                x_next[:] = next_state
        if not (np.isfinite(new_states).all() and np.isfinite(new_controls).all()):
            return None
        cost = self.total_cost(theta, new_states, new_controls)
        if not np.isfinite(cost):
            return None
        return _Iterate(new_states, new_controls, new_gaps, cost)


def _grown(regularisation: float, options: NewtonOptions) -> float:
    """``regularisation`` raised one step: by ``regularisation_growth``, at least to the initial value."""
    return max(options.initial_regularisation, regularisation * options.regularisation_growth)


def next_regularisation(step_size: float, regularisation: float, options: NewtonOptions) -> float:
    """The regularisation of the next Newton iteration, after a step of ``step_size`` was
    accepted at ``regularisation``, under the solver's ``options`` (:class:`NewtonOptions`).

    A short step (below ``short_step``) raises it by ``regularisation_growth``, at most to
    ``short_step_max_regularisation``; one accepted at or above that ceiling sets it to 0, since
    damping did not lengthen the steps. A full step, or one at the initial regularisation or
    below, sets it to 0; any other step lowers it by ``regularisation_growth``.
    """
    if step_size < options.short_step:
        if regularisation >= options.short_step_max_regularisation:
            return 0.0
        return min(_grown(regularisation, options), options.short_step_max_regularisation)
    if step_size == 1.0 or regularisation <= options.initial_regularisation:
        return 0.0
    return regularisation / options.regularisation_growth


def _newton_problem(first_order, hessians, gaps, h_x, h_xx, columns):
    """The Newton step's LQ problem (one column), with PDP's parameter columns appended if given."""
    linear_x, linear_u = first_order.l_x[:, :, None], first_order.l_u[:, :, None]
    forcing, final_linear = gaps[:, :, None], h_x[:, None]
    if columns is not None:
        H_xtheta, H_utheta, E, h_xtheta = columns
        linear_x = np.concatenate([linear_x, H_xtheta], axis=2)
        linear_u = np.concatenate([linear_u, H_utheta], axis=2)
        forcing = np.concatenate([forcing, E], axis=2)
        final_linear = np.concatenate([final_linear, h_xtheta], axis=1)
    return stage_problem(
        first_order.F, first_order.G, hessians, linear_x, linear_u, forcing, h_xx, final_linear
    )


def _quadratic(slope: float, curvature: float):
    """The model's change alpha slope + alpha^2 curvature / 2 as a function of alpha."""
    return lambda step_size: step_size * slope + 0.5 * step_size**2 * curvature


class _GapModel:
    """The LQ model's cost change along a step that also closes gaps, as a function of alpha.

    For the full step (alpha = 1) of an unregularised pass it is the LQ problem's optimal value
    from dx_0 = 0, which the backward pass's value functions give without a rollout:

        sum_k L_{k+1}' f_k + f_k' S_{k+1} f_k / 2 - k_k' Q_uu,k k_k / 2

    (the value function's constant term, built up stage by stage; equal to slope + curvature / 2
    of :func:`_gap_model` to rounding, 1.5e-14 relative on R2 and R4). Shorter steps, and a
    regularised pass (whose policy solves another LQ problem), use the linear rollout of
    :func:`_gap_model`, made once when first needed.
    """

    def __init__(self, problem, policy: LQPolicy, first_order, h_x, exact_full_step: bool):
        self._arguments = (problem, policy, first_order, h_x)
        self._full_step = _lq_optimal_value(problem, policy) if exact_full_step else None
        self._slope_curvature = None

    def __call__(self, step_size: float) -> float:
        if step_size == 1.0 and self._full_step is not None:
            return self._full_step
        if self._slope_curvature is None:
            self._slope_curvature = _gap_model(*self._arguments)
        slope, curvature = self._slope_curvature
        return step_size * slope + 0.5 * step_size**2 * curvature


def _lq_optimal_value(problem, policy: LQPolicy) -> float:
    """The optimal value of the Newton column's LQ problem from dx_0 = 0 (see :class:`_GapModel`)."""
    n = problem.final_hessian.shape[0]
    S, L = policy.values[1:, :, :n], policy.values[1:, :, n]
    f, k = problem.forcing[:, :, 0], policy.feedforward[:, :, 0]
    return float(
        np.einsum("ki,ki->", L, f)
        + 0.5 * np.einsum("ki,kij,kj->", f, S, f)
        - 0.5 * np.einsum("ki,kij,kj->", k, policy.control_hessian, k)
    )


def _gap_model(problem, policy: LQPolicy, first_order, h_x) -> tuple[float, float]:
    """Slope and curvature of the LQ model along the step when gaps remain (a linear rollout)."""
    n = problem.final_hessian.shape[0]
    dX, dU = forward_pass(
        problem.dynamics,
        policy.gains,
        policy.feedforward[:, :, :1],
        problem.forcing[:, :, :1],
        np.zeros((n, 1)),
    )
    dx, du = dX[:, :, 0], dU[:, :, 0]
    slope = float(np.sum(first_order.l_x * dx[:-1]) + np.sum(first_order.l_u * du) + h_x.dot(dx[-1]))
    dz = np.concatenate([du, dx[:-1]], axis=1)
    curvature = float(
        np.einsum("ki,kij,kj->", dz, problem.hessian, dz) + dx[-1].dot(problem.final_hessian.dot(dx[-1]))
    )
    return slope, curvature


def _feasible_model(policy: LQPolicy) -> tuple[float, float]:
    """Slope sum Q_u' k and curvature sum k' Q_uu k of the LQ model on a feasible iterate."""
    feedforward = policy.feedforward[:, :, 0]
    slope = float(np.sum(policy.control_gradient[:, :, 0] * feedforward))
    curvature = float(np.einsum("ki,kij,kj->", feedforward, policy.control_hessian, feedforward))
    return slope, curvature


def _checked_policy(policy: Policy, horizon: int, n: int, m: int) -> Policy:
    """``policy`` as float arrays of the shapes of ``horizon`` stages; a ValueError names the
    field. Non-finite entries are allowed: the closed-loop rollout then fails and the solve
    starts from the policy's controls."""
    shapes = {"controls": (horizon, m), "states": (horizon, n), "gains": (horizon, m, n)}
    arrays = {}
    for name, shape in shapes.items():
        array = np.asarray(getattr(policy, name), dtype=float)
        if array.shape != shape:
            raise ValueError(f"initial_policy: expected {name} of shape {shape}, got {array.shape}")
        arrays[name] = array
    return Policy(**arrays)


def _require(condition: bool, name: str, expected: str, value) -> None:
    if not condition:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
