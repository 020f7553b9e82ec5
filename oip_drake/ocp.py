"""Solvers of the agent's finite-horizon optimal control problem (OCP).

    minimise  sum_{k=0}^{N-1} l(x_k, u_k; theta) + h(x_N; theta)
    subject to x_{k+1} = F(x_k, u_k; theta), x_0 given.

:class:`NewtonOCPSolver` is the default: a stage-wise Newton method (DDP with the exact Hessian of
the Lagrangian, i.e. including the lambda' F_xx terms), Levenberg-Marquardt regularisation of
Q_uu, an Armijo line search on the total cost with closed-loop rollouts, and a warm start from a
feedback policy. :class:`MathematicalProgramOCPSolver` states the same OCP as a Drake
``MathematicalProgram`` (solved by SNOPT or IPOPT) for cross-checks and cold starts.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from oip_drake.derivatives import ModelDerivatives, StageFirstOrder, derivatives_for
from oip_drake.model import ControlModel
from oip_drake.validation import finite_vector, positive_number


@dataclass(frozen=True)
class NewtonOptions:
    """Settings of :class:`NewtonOCPSolver`."""

    #: Converged when max_k |dJ/du_k| (the reduced gradient) is below this.
    gradient_tolerance: float = 1e-9
    max_iterations: int = 100
    #: The cap when the solve starts from an ``initial_policy`` (a warm start); None: the same
    #: as ``max_iterations``. A warm start that needs many iterations is usually a lost cause.
    warm_max_iterations: int | None = None
    #: Armijo sufficient-decrease constant.
    armijo: float = 1e-4
    #: Line-search step factors tried in order.
    step_sizes: tuple[float, ...] = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01, 1e-3)
    #: Regularisation added to Q_uu when it is not positive definite or no step is accepted.
    initial_regularisation: float = 1e-6
    regularisation_growth: float = 10.0
    max_regularisation: float = 1e10

    def __post_init__(self) -> None:
        _require(
            self.gradient_tolerance > 0, "gradient_tolerance", "a positive number", self.gradient_tolerance
        )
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
        _require(
            len(self.step_sizes) > 0 and all(0 < a <= 1 for a in self.step_sizes),
            "step_sizes", "a non-empty sequence of numbers in (0, 1]", self.step_sizes,
        )  # fmt: skip


@dataclass
class Policy:
    """A feedback policy over N stages: u_k = controls[k] + gains[k] (x_k - states[k])."""

    controls: np.ndarray  # (N, m)
    states: np.ndarray  # (N, n): the reference state at the start of each stage
    gains: np.ndarray  # (N, m, n)

    def shifted(self, offset: int) -> Policy:
        """The same policy with its first ``offset`` stages dropped."""
        return Policy(self.controls[offset:], self.states[offset:], self.gains[offset:])


@dataclass
class OCPSolution:
    """The solution of one OCP: N stages, states and costates at N + 1 times."""

    states: np.ndarray  # (N + 1, n)
    controls: np.ndarray  # (N, m)
    costates: np.ndarray  # (N + 1, n): lambda_0 .. lambda_N
    feedback_gains: np.ndarray  # (N, m, n)
    cost: float
    iterations: int
    converged: bool
    gradient_norm: float
    message: str = ""
    first_order: StageFirstOrder | None = field(default=None, repr=False)

    @property
    def horizon(self) -> int:
        return self.controls.shape[0]

    def policy(self) -> Policy:
        return Policy(self.controls, self.states[:-1], self.feedback_gains)


def adjoint_costates(first_order: StageFirstOrder, final_gradient: np.ndarray) -> np.ndarray:
    """lambda_N = h_x, lambda_k = l_x + F' lambda_{k+1}: the costates at times 0 .. N."""
    horizon = first_order.F.shape[0]
    costates = np.empty((horizon + 1, final_gradient.shape[0]))
    costates[horizon] = final_gradient
    F, l_x = first_order.F, first_order.l_x
    for k in range(horizon - 1, -1, -1):
        costates[k] = l_x[k] + costates[k + 1].dot(F[k])
    return costates


class NewtonOCPSolver:
    """Stage-wise Newton (exact-Hessian DDP) solver of the OCP for one model and dt."""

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
    ) -> OCPSolution:
        """Solves the OCP from ``initial_state`` over ``horizon`` stages.

        Starts from ``initial_policy`` rolled out in closed loop from ``initial_state`` when given,
        else from ``initial_controls`` (N, m), else from the model's nominal input.
        Returns the best iterate; ``converged`` says whether the gradient test was met.
        """
        model = self.model
        theta = finite_vector(theta, model.parameter_size, "theta")
        x0 = finite_vector(initial_state, model.state_size, "initial_state")
        if not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
        horizon = int(horizon)
        # Trial rollouts may overflow; they are rejected as non-finite, so numpy's warnings are noise.
        with np.errstate(over="ignore", invalid="ignore"):
            states, controls = self._initial_trajectory(theta, x0, horizon, initial_controls, initial_policy)
            options = self.options
            cap = options.max_iterations
            if initial_policy is not None and options.warm_max_iterations is not None:
                cap = options.warm_max_iterations
            return self._newton(theta, states, controls, cap)

    def rollout(self, theta: np.ndarray, initial_state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Open-loop states (N + 1, n) under ``controls`` (N, m)."""
        step = self.derivatives.step
        states = np.empty((controls.shape[0] + 1, initial_state.shape[0]))
        states[0] = initial_state
        for k in range(controls.shape[0]):
            states[k + 1] = step(states[k], controls[k], theta)
        return states

    def total_cost(self, theta: np.ndarray, states: np.ndarray, controls: np.ndarray) -> float:
        running = self.derivatives.running_cost(states[:-1], controls, theta)
        return float(np.sum(running) + self.derivatives.final(states[-1], theta)[0])

    # --- internals --------------------------------------------------------------------------

    def _initial_trajectory(self, theta, x0, horizon, initial_controls, initial_policy):
        m = self.model.input_size
        if initial_policy is not None:
            if initial_policy.controls.shape != (horizon, m):
                raise ValueError(
                    f"initial_policy: expected controls of shape {(horizon, m)}, "
                    f"got {initial_policy.controls.shape}"
                )
            states, controls = self._closed_loop(theta, x0, initial_policy, 1.0, None)
            if np.all(np.isfinite(states)) and np.all(np.isfinite(controls)):
                return states, controls
            initial_controls = initial_policy.controls
        if initial_controls is None:
            initial_controls = np.tile(self.model.nominal_input(theta), (horizon, 1))
        controls = np.array(initial_controls, dtype=float)
        if controls.shape != (horizon, m):
            raise ValueError(f"initial_controls: expected shape {(horizon, m)}, got {controls.shape}")
        if not np.all(np.isfinite(controls)):
            raise ValueError("initial_controls: expected finite numbers")
        states = self.rollout(theta, x0, controls)
        if not np.all(np.isfinite(states)):
            controls = np.tile(self.model.nominal_input(theta), (horizon, 1))
            states = self.rollout(theta, x0, controls)
        return states, controls

    def _closed_loop(self, theta, x0, policy: Policy, step_size, feedforward):
        """Rolls out u_k = u_ref + step_size * feedforward + K (x_k - x_ref)."""
        step = self.derivatives.step
        horizon = policy.controls.shape[0]
        states = np.empty((horizon + 1, x0.shape[0]))
        controls = np.empty_like(policy.controls)
        states[0] = x0
        reference_controls = policy.controls
        if feedforward is not None:
            reference_controls = reference_controls + step_size * feedforward
        for k in range(horizon):
            controls[k] = reference_controls[k] + policy.gains[k].dot(states[k] - policy.states[k])
            states[k + 1] = step(states[k], controls[k], theta)
        return states, controls

    def _newton(self, theta, states, controls, max_iterations: int) -> OCPSolution:
        options = self.options
        derivatives = self.derivatives
        n, m = self.model.state_size, self.model.input_size
        horizon = controls.shape[0]
        cost = self.total_cost(theta, states, controls)
        regularisation = 0.0
        iterations = 0
        message = "iteration limit reached"
        converged = False
        gains = np.zeros((horizon, m, n))
        while True:
            first_order = derivatives.first_order(states[:-1], controls, theta)
            _, h_x, h_xx, _ = derivatives.final(states[-1], theta)
            costates = adjoint_costates(first_order, h_x)
            gradient = first_order.l_u + np.einsum("kij,ki->kj", first_order.G, costates[1:])
            gradient_norm = float(np.max(np.abs(gradient)))
            if not np.isfinite(gradient_norm):
                message = "non-finite gradient"
                break
            if gradient_norm <= options.gradient_tolerance:
                converged = True
                message = "converged"
                if iterations == 0:
                    gains = self._gains(first_order, costates, states, controls, theta, h_xx)
                break
            if iterations >= max_iterations:
                break
            exact = derivatives.hessians(states[:-1], controls, costates[1:], theta)
            # The exact Newton step first; where the Lagrangian Hessian is indefinite (far from
            # the solution) or that step fails the line search, a Gauss-Newton step (the
            # Hessians of the costs alone, lambda = 0) with growing regularisation.
            step = self._step(
                theta, states, controls, cost, first_order, gradient, exact, h_xx, regularisation, None
            )
            if step is None:
                zero_costates = np.zeros_like(costates[1:])
                gauss_newton = derivatives.hessians(states[:-1], controls, zero_costates, theta)
                step = self._step(
                    theta,
                    states,
                    controls,
                    cost,
                    first_order,
                    gradient,
                    gauss_newton,
                    h_xx,
                    regularisation,
                    None,
                )
            if step is None:
                message = "no descent step found"
                break
            states, controls, cost, gains, step_size, regularisation = step
            iterations += 1
            if step_size == 1.0 or regularisation <= options.initial_regularisation:
                regularisation = 0.0
            else:
                regularisation /= options.regularisation_growth
        return OCPSolution(
            states=states,
            controls=controls,
            costates=costates,
            feedback_gains=gains,
            cost=cost,
            iterations=iterations,
            converged=converged,
            gradient_norm=gradient_norm,
            message=message,
            first_order=first_order,
        )

    def _step(
        self, theta, states, controls, cost, first_order, gradient, hessians, h_xx, regularisation, attempts
    ):
        """One line-searched step; grows the regularisation up to ``attempts`` times (None: to the cap)."""
        options = self.options
        H_xx, H_xu, H_uu = hessians
        tried = 0
        while attempts is None or tried < attempts:
            tried += 1
            backward = self._backward(first_order, gradient, H_xx, H_xu, H_uu, h_xx, regularisation)
            if backward is not None:
                feedforward, gains, expected_linear, expected_quadratic = backward
                policy = Policy(controls, states[:-1], gains)
                # Near the solution the decrease is below what the cost resolves in floating
                # point; then a step that does not raise the cost beyond rounding is accepted
                # (the gradient test, not the cost, decides convergence).
                resolution = 1e-13 * max(1.0, abs(cost))
                for step_size in options.step_sizes:
                    new_states, new_controls = self._closed_loop(
                        theta, states[0], policy, step_size, feedforward
                    )
                    new_cost = self.total_cost(theta, new_states, new_controls)
                    expected = -(step_size * expected_linear + step_size**2 * expected_quadratic)
                    if np.isfinite(new_cost) and (
                        cost - new_cost >= options.armijo * expected
                        or (expected <= resolution and new_cost <= cost + resolution)
                    ):
                        return new_states, new_controls, new_cost, gains, step_size, regularisation
            regularisation = self._grow(regularisation)
            if regularisation > options.max_regularisation:
                return None
        return None

    def _grow(self, regularisation: float) -> float:
        options = self.options
        return max(options.initial_regularisation, regularisation * options.regularisation_growth)

    def _gains(self, first_order, costates, states, controls, theta, h_xx):
        """Feedback gains at a converged point (for warm starts), from one backward pass."""
        H_xx, H_xu, H_uu = self.derivatives.hessians(states[:-1], controls, costates[1:], theta)
        zero_gradient = np.zeros_like(controls)
        regularisation = 0.0
        while regularisation <= self.options.max_regularisation:
            backward = self._backward(first_order, zero_gradient, H_xx, H_xu, H_uu, h_xx, regularisation)
            if backward is not None:
                return backward[1]
            regularisation = self._grow(regularisation)
        return np.zeros((controls.shape[0], controls.shape[1], states.shape[1]))

    def _backward(self, first_order, gradient, H_xx, H_xu, H_uu, h_xx, regularisation):
        """Riccati pass of the Newton LQ subproblem; None when Q_uu is not positive definite."""
        F, G = first_order.F, first_order.G
        horizon, n, m = G.shape
        S = h_xx
        s = np.zeros(n)
        feedforward = np.empty((horizon, m))
        gains = np.empty((horizon, m, n))
        expected_linear = 0.0
        expected_quadratic = 0.0
        identity = np.eye(m)
        for k in range(horizon - 1, -1, -1):
            Gk, Fk = G[k], F[k]
            SG = S.dot(Gk)
            SF = S.dot(Fk)
            Qu = gradient[k] + Gk.T.dot(s)
            Qx = Fk.T.dot(s)
            Quu = H_uu[k] + Gk.T.dot(SG)
            Qux = H_xu[k].T + Gk.T.dot(SF)
            Qxx = H_xx[k] + Fk.T.dot(SF)
            regularised = Quu + regularisation * identity if regularisation else Quu
            try:
                cholesky = np.linalg.cholesky(regularised)
                solution = np.linalg.solve(cholesky.T, np.linalg.solve(cholesky, np.column_stack([Qu, Qux])))
            except np.linalg.LinAlgError:
                return None
            if not np.all(np.isfinite(solution)):
                return None
            kff = -solution[:, 0]
            K = -solution[:, 1:]
            feedforward[k] = kff
            gains[k] = K
            QuuK = Quu.dot(K)
            s = Qx + K.T.dot(Quu.dot(kff)) + K.T.dot(Qu) + Qux.T.dot(kff)
            S = Qxx + K.T.dot(QuuK) + K.T.dot(Qux) + Qux.T.dot(K)
            S = 0.5 * (S + S.T)
            expected_linear += kff.dot(Qu)
            expected_quadratic += 0.5 * kff.dot(Quu.dot(kff))
        return feedforward, gains, expected_linear, expected_quadratic


def _require(condition: bool, name: str, expected: str, value) -> None:
    if not condition:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
