"""The agent's OCP as a Drake ``MathematicalProgram``, solved by SNOPT or IPOPT.

    minimise  sum_{k=0}^{N-1} l(x_k, u_k; theta) + h(x_N; theta)
    subject to x_{k+1} = F(x_k, u_k; theta), x_0 given.

:class:`MathematicalProgramOCPSolver` is the general-purpose reference next to the fast
:class:`~oip_drake.ocp.NewtonOCPSolver`:

* **Cross-checks.** The program is built from the model's own scalar-generic equations evaluated on
  the decision variables (``pydrake.symbolic``), and Drake differentiates those expressions itself.
  It shares no derivative code with the Newton solver (which runs on the compiled evaluators of
  :mod:`oip_drake.derivatives`), so agreement of the two solutions tests both.
* **Cold starts.** A general NLP solver does not need a good initial policy.
* **Future constrained variants.** :meth:`MathematicalProgramOCPSolver.build_program` returns the
  program before it is solved, so input bounds, obstacles or other constraints can be added to it
  and the result solved with :meth:`MathematicalProgramOCPSolver.solve_program`.

It is far too slow to re-solve the OCP at every estimator update: about 0.1 s at
N = 20 and 1 s at N = 50 on the quadrotor with SNOPT, against a few milliseconds for Newton.

Formulation (multiple shooting): decision variables x_0..x_N and u_0..u_{N-1}; x_0 is fixed by a
bounding box; each row of each dynamics defect x_{k+1} - F(x_k, u_k) = 0 is its own constraint, so
Drake classifies the linear rows (e.g. position integration) as linear equality constraints and the
rest as (quadratic or general) expression constraints; costs are added as symbolic expressions
(the quadrotor's thrust cost becomes a ``QuadraticCost``). Measured on the quadrotor (SNOPT,
tolerance 1e-10): this took 0.13 s at N = 20 and 0.88 s at N = 50, against 0.36 s and 2.2 s for
Python ``AddConstraint(func, ...)`` callbacks evaluating the model code with ``AutoDiffXd`` per
stage, and 0.14 s and 1.26 s for one vector constraint per stage.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    MathematicalProgramResult,
    SnoptSolver,
    SolverOptions,
)
from pydrake.symbolic import Expression

from oip_drake.model import ControlModel
from oip_drake.ocp import NewtonOCPSolver, OCPSolution, adjoint_costates, reduced_gradient
from oip_drake.validation import finite_vector

SOLVERS = ("snopt", "ipopt")

#: SNOPT major and total minor iteration limits (generous: cold starts at N = 100 need thousands).
SNOPT_MAJOR_ITERATIONS = 20000
SNOPT_ITERATIONS = 10_000_000
#: IPOPT iteration limit.
IPOPT_ITERATIONS = 20000


@dataclass
class OCPProgram:
    """A built, not yet solved, OCP program with its decision variables.

    ``states`` is an (N + 1, n) and ``controls`` an (N, m) array of ``symbolic.Variable``.
    Constraints and costs may be added to ``prog`` before :meth:`MathematicalProgramOCPSolver.solve_program`.

    Args:
        prog: the program.
        states: the state variables (N + 1, n).
        controls: the input variables (N, m).
        theta: the parameters it was built with (s,).
        initial_state: the fixed start state x_0 (n,).
    """

    prog: MathematicalProgram
    states: np.ndarray
    controls: np.ndarray
    theta: np.ndarray
    initial_state: np.ndarray

    @property
    def horizon(self) -> int:
        """N, the number of stages."""
        return self.controls.shape[0]


class MathematicalProgramOCPSolver:
    """Solves the OCP of one model and dt as a Drake ``MathematicalProgram`` (SNOPT or IPOPT).

    ``tolerance`` sets SNOPT's "Major optimality tolerance" and "Major feasibility tolerance"
    (both relative, scaled by SNOPT) or IPOPT's "tol". ``solver_options`` adds or overrides options
    of the chosen solver by name (e.g. ``{"Print file": "snopt.out"}``).

    The returned :class:`~oip_drake.ocp.OCPSolution` is filled as follows:

    * ``states``, ``controls``: the program's solution (the states are decision variables, so they
      satisfy the dynamics only to the feasibility tolerance; ``message`` reports the largest
      dynamics defect).
    * ``costates``: from the adjoint recursion lambda_N = h_x, lambda_k = l_x + F' lambda_{k+1}
      along the solution, with the derivatives of :mod:`oip_drake.derivatives` (not the solver's
      multipliers, whose sign and scaling conventions differ between solvers).
    * ``gradient_norm``: max_k |l_u + G' lambda_{k+1}|, the reduced gradient (the Newton solver
      tests and reports its backward pass's closed-loop gradient max |Q_u| instead, which vanishes
      at the same points); it is the first-order optimality measure of the unconstrained OCP only,
      so it need not vanish when constraints were added to the program.
    * ``feedback_gains``: zeros of shape (N, m, n); a general NLP solver yields no feedback policy.
      For a warm-startable policy, pass ``controls`` to ``NewtonOCPSolver.solve`` as
      ``initial_controls`` (it then needs zero to two iterations and computes the gains).
    * ``iterations``: -1 (Drake reports no iteration count for SNOPT or IPOPT).
    * ``converged``: ``result.is_success()``; SNOPT's exit codes 1-3 ("optimal", "feasible point
      found", "requested accuracy could not be achieved") count as success. When SNOPT fails, the
      solve is retried once with "Crash option" 0 (unless ``solver_options`` sets it): started
      exactly at a solution of a program with only linear constraints, SNOPT otherwise stalls
      (exit 41) and returns a worse point than its initial guess.
    """

    def __init__(
        self,
        model: ControlModel,
        dt: float,
        solver: str = "snopt",
        tolerance: float = 1e-10,
        solver_options: Mapping[str, float | int | str] | None = None,
    ):
        if not isinstance(model, ControlModel):
            raise ValueError(f"model: expected a ControlModel, got {type(model).__name__}")
        if not _is_positive_number(dt):
            raise ValueError(f"dt: expected a positive finite number, got {dt!r}")
        if not isinstance(solver, str) or solver.lower() not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        if not _is_positive_number(tolerance):
            raise ValueError(f"tolerance: expected a positive finite number, got {tolerance!r}")
        if solver_options is not None and not (
            isinstance(solver_options, Mapping) and all(isinstance(key, str) for key in solver_options)
        ):
            raise ValueError(
                f"solver_options: expected a mapping from option names to values, got {solver_options!r}"
            )
        self.model = model
        self.dt = float(dt)
        self.solver_name = solver.lower()
        self.tolerance = float(tolerance)
        self._newton = NewtonOCPSolver(model, self.dt)
        self.derivatives = self._newton.derivatives
        self._solver = SnoptSolver() if self.solver_name == "snopt" else IpoptSolver()
        label = self.solver_name.upper()
        if not self._solver.available():
            raise RuntimeError(f"solver: {label} is not available in this build of Drake")
        if not self._solver.enabled():
            raise RuntimeError(f"solver: {label} is available but not enabled (check its license settings)")
        extra = dict(solver_options or {})
        self._options = self._make_options(extra)
        self._retry_options = None
        if self.solver_name == "snopt" and "Crash option" not in extra:
            self._retry_options = self._make_options({**extra, "Crash option": 0})

    # --- public -----------------------------------------------------------------------------

    def solve(
        self,
        theta: np.ndarray,
        initial_state: np.ndarray,
        horizon: int,
        initial_controls: np.ndarray | None = None,
    ) -> OCPSolution:
        """Solves the OCP with parameters ``theta`` from ``initial_state`` over ``horizon`` stages.

        The initial guess is the rollout of ``initial_controls`` (N, m), by default the model's
        nominal input at every stage.
        """
        return self.solve_program(self.build_program(theta, initial_state, horizon, initial_controls))

    def build_program(
        self,
        theta: np.ndarray,
        initial_state: np.ndarray,
        horizon: int,
        initial_controls: np.ndarray | None = None,
    ) -> OCPProgram:
        """Builds the multiple-shooting program, with its initial guess set, without solving it.

        The arguments are those of :meth:`solve`: ``theta`` (s,), ``initial_state`` (n,), the
        ``horizon`` N and optional ``initial_controls`` (N, m) for the initial guess.
        """
        model = self.model
        n, m = model.state_size, model.input_size
        theta = finite_vector(theta, model.parameter_size, "theta")
        x0 = finite_vector(initial_state, n, "initial_state")
        if isinstance(horizon, bool) or not (isinstance(horizon, (int, np.integer)) and horizon >= 1):
            raise ValueError(f"horizon: expected an integer >= 1, got {horizon!r}")
        horizon = int(horizon)
        if initial_controls is None:
            controls_guess = np.tile(model.nominal_input(theta), (horizon, 1)).astype(float)
        else:
            try:
                controls_guess = np.array(initial_controls, dtype=float)
            except (TypeError, ValueError):
                raise ValueError(f"initial_controls: expected an array of shape {(horizon, m)}") from None
            if controls_guess.shape != (horizon, m):
                raise ValueError(
                    f"initial_controls: expected shape {(horizon, m)}, got {controls_guess.shape}"
                )
            if not np.all(np.isfinite(controls_guess)):
                raise ValueError("initial_controls: expected finite numbers")
        with np.errstate(over="ignore", invalid="ignore"):
            states_guess = self._newton.rollout(theta, x0, controls_guess)
        if not np.all(np.isfinite(states_guess)):
            # A diverging rollout is no use as a guess; hold the start state instead.
            states_guess = np.tile(x0, (horizon + 1, 1))

        prog = MathematicalProgram()
        X = prog.NewContinuousVariables(horizon + 1, n, "x")
        U = prog.NewContinuousVariables(horizon, m, "u")
        prog.AddBoundingBoxConstraint(x0, x0, X[0])
        to_expression = np.vectorize(Expression, otypes=[object])
        Xe, Ue = to_expression(X), to_expression(U)
        # numpy's object loops over Drake scalars raise spurious floating-point flags (seen under
        # pytest); the model code computes nothing numeric here (theta was checked finite).
        with np.errstate(invalid="ignore"):
            self._add_stages(prog, Xe, Ue, theta)
        prog.SetInitialGuess(X, states_guess)
        prog.SetInitialGuess(U, controls_guess)
        return OCPProgram(prog=prog, states=X, controls=U, theta=theta, initial_state=x0)

    def solve_program(self, program: OCPProgram) -> OCPSolution:
        """Solves a program from :meth:`build_program` (possibly with constraints added)."""
        result = self._solver.Solve(program.prog, None, self._options)
        retried = False
        if not result.is_success() and self._retry_options is not None:
            # SNOPT can stall (exit 41) when started exactly at a solution of a program whose
            # constraints are all linear (seen on the point mass, warm-started from its own
            # solution); an all-slack initial basis avoids that.
            retry = self._solver.Solve(program.prog, None, self._retry_options)
            if retry.is_success():
                result, retried = retry, True
        return self._solution(program, result, retried)

    # --- internals --------------------------------------------------------------------------

    def _add_stages(self, prog, Xe, Ue, theta) -> None:
        """Dynamics constraints and costs, from the model's equations on the decision variables."""
        model = self.model
        n = model.state_size
        horizon = Ue.shape[0]
        dt = self.dt
        for k in range(horizon):
            next_state = np.asarray(model.discrete_dynamics(Xe[k], Ue[k], theta, dt), dtype=object).reshape(
                -1
            )
            if next_state.shape != (n,):
                raise ValueError(
                    f"model {model.name}: discrete_dynamics returned shape {next_state.shape}, "
                    f"expected ({n},)"
                )
            for i in range(n):
                # One row per constraint: Drake recognises the linear rows as linear constraints.
                prog.AddConstraint(Xe[k + 1, i] - next_state[i], 0.0, 0.0)
            _add_cost(prog, model.running_cost(Xe[k], Ue[k], theta))
        _add_cost(prog, model.final_cost(Xe[horizon], theta))

    def _make_options(self, extra: dict) -> SolverOptions:
        options = SolverOptions()
        solver_id = self._solver.solver_id()
        if self.solver_name == "snopt":
            settings = {
                "Major optimality tolerance": self.tolerance,
                "Major feasibility tolerance": self.tolerance,
                "Major iterations limit": SNOPT_MAJOR_ITERATIONS,
                "Iterations limit": SNOPT_ITERATIONS,
            }
        else:
            settings = {"tol": self.tolerance, "max_iter": IPOPT_ITERATIONS}
        settings.update(extra)
        for key, value in settings.items():
            if isinstance(value, bool) or not isinstance(value, (int, float, str, np.integer, np.floating)):
                raise ValueError(
                    f"solver_options: option {key!r} must be a number or a string, got {value!r}"
                )
            if isinstance(value, (np.integer, np.floating)):
                value = value.item()
            options.SetOption(solver_id, key, value)
        return options

    def _solution(self, program: OCPProgram, result: MathematicalProgramResult, retried: bool) -> OCPSolution:
        derivatives = self.derivatives
        theta = program.theta
        horizon = program.horizon
        n, m = self.model.state_size, self.model.input_size
        states = np.asarray(result.GetSolution(program.states), dtype=float).reshape(horizon + 1, n)
        controls = np.asarray(result.GetSolution(program.controls), dtype=float).reshape(horizon, m)
        first_order = derivatives.first_order(states[:-1], controls, theta)
        _, h_x, _, _ = derivatives.final(states[-1], theta)
        costates = adjoint_costates(first_order, h_x)
        gradient_norm = float(np.max(np.abs(reduced_gradient(first_order, costates))))
        defect = float(np.max(np.abs(self._newton.gaps(theta, states, controls))))
        cost = self._newton.total_cost(theta, states, controls)
        if self.solver_name == "snopt":
            status = f"SNOPT info {result.get_solver_details().info}"
            if retried:
                status += ", on a retry with Crash option 0"
        else:
            status = f"IPOPT {result.get_solver_details().ConvertStatusToString()}"
        message = f"{result.get_solution_result().name} ({status}); max dynamics defect {defect:.3g}"
        return OCPSolution(
            states=states,
            controls=controls,
            costates=costates,
            feedback_gains=np.zeros((horizon, m, n)),
            cost=cost,
            iterations=-1,
            converged=bool(result.is_success()),
            gradient_norm=gradient_norm,
            message=message,
            first_order=first_order,
            gap_norm=defect,
        )


def _add_cost(prog: MathematicalProgram, cost) -> None:
    """Adds a symbolic cost term; terms without decision variables are dropped (a constant offset)."""
    if not isinstance(cost, Expression):
        cost = Expression(cost)
    if cost.GetVariables().empty():
        return
    prog.AddCost(cost)


def _is_positive_number(value) -> bool:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        return False
    return math.isfinite(float(value)) and float(value) > 0
