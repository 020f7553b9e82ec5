"""Derivatives of a :class:`~oip_drake.model.ControlModel`, derived once with Drake symbolic.

Every derivative the Newton solver and PDP need is derived from the model's own scalar-generic
equations with ``pydrake.symbolic``: the discrete map F(x, u; theta) = x + dt f, its Jacobians
F_x, G = F_u and E = F_theta, the running cost and its gradients, the Hamiltonian
H = l + lambda' F and its Hessians (these include the lambda' F_xx terms) and the final cost with
its derivatives. The expressions are then compiled, with common subexpressions shared, into numpy
code that evaluates them over the whole horizon at once (one numpy operation per expression node,
not one Python call per time step). Evaluating symbolic expressions or ``AutoDiffXd`` step by step
from Python is about 100 times slower (measured: 7.6 ms for F, G over 100 steps with AutoDiffXd
against about 0.1 ms vectorised).

An ``AutoDiffXd`` path (:class:`AutoDiffDerivatives`) evaluates the same quantities from the model
code without the symbolic layer, for cross-checks.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np
import pydrake.math as drake_math
from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, ExpressionKind, Jacobian, MakeVectorVariable

from oip_drake.model import ControlModel, check_model
from oip_drake.validation import parses_as_float

_UNARY_FUNCTIONS = {
    ExpressionKind.Sin: "sin",
    ExpressionKind.Cos: "cos",
    ExpressionKind.Tan: "tan",
    ExpressionKind.Asin: "asin",
    ExpressionKind.Acos: "acos",
    ExpressionKind.Atan: "atan",
    ExpressionKind.Sinh: "sinh",
    ExpressionKind.Cosh: "cosh",
    ExpressionKind.Tanh: "tanh",
    ExpressionKind.Exp: "exp",
    ExpressionKind.Log: "log",
    ExpressionKind.Sqrt: "sqrt",
    ExpressionKind.Abs: "abs_",
}
_BINARY_FUNCTIONS = {
    ExpressionKind.Atan2: "atan2",
    ExpressionKind.Min: "min_",
    ExpressionKind.Max: "max_",
}

_VECTOR_NAMESPACE = {
    **{
        name: getattr(np, name)
        for name in ("sin", "cos", "tan", "sinh", "cosh", "tanh", "exp", "log", "sqrt")
    },
    "asin": np.arcsin,
    "acos": np.arccos,
    "atan": np.arctan,
    "atan2": np.arctan2,
    "abs_": np.abs,
    "min_": np.minimum,
    "max_": np.maximum,
    "np": np,
}
_FLOAT_NAMESPACE = {
    **{name: getattr(math, name) for name in ("sin", "cos", "tan", "asin", "acos", "atan", "atan2")},
    **{name: getattr(math, name) for name in ("sinh", "cosh", "tanh", "exp", "log", "sqrt")},
    "abs_": abs,
    "min_": min,
    "max_": max,
    "np": np,
}
_GENERIC_NAMESPACE = {
    **{name: getattr(drake_math, name) for name in ("sin", "cos", "tan", "asin", "acos", "atan", "atan2")},
    **{name: getattr(drake_math, name) for name in ("sinh", "cosh", "tanh", "exp", "log", "sqrt")},
    "abs_": drake_math.abs,
    "min_": drake_math.min,
    "max_": drake_math.max,
    "np": np,
}


_ZERO = repr(0.0)


def _is_zero(expression: Expression) -> bool:
    return expression.get_kind() == ExpressionKind.Constant and expression.Evaluate() == 0.0


class _Compiler:
    """Turns a set of named symbolic arrays into the source of one Python function.

    Each distinct subexpression becomes one temporary, so shared terms are computed once.
    """

    def __init__(self, inputs: dict[str, np.ndarray], vectorised: bool, float_inputs: bool):
        self._names: dict[int, str] = {}
        self._input_lines: list[str] = []
        self._vectorised = vectorised
        self._unpacked: dict[str, list[str]] = {}
        for array_name, variables in inputs.items():
            per_sample = array_name != "theta"
            for index, variable in enumerate(variables):
                code_name = f"{array_name}_{index}"
                self._names[variable.get_id()] = code_name
                if vectorised and per_sample:
                    self._input_lines.append(f"    {code_name} = {array_name}[:, {index}]")
                elif float_inputs:
                    # Python floats: scalar arithmetic on them is several times faster than on
                    # numpy scalars, and one tolist() call replaces an index call per entry.
                    self._unpacked.setdefault(array_name, []).append(code_name)
                else:
                    self._input_lines.append(f"    {code_name} = {array_name}[{index}]")
        self._memo: dict[str, str] = {}
        self._lines: list[str] = []
        self._used: set[str] = set()

    def _temporary(self, code: str) -> str:
        name = f"t{len(self._lines)}"
        self._lines.append(f"    {name} = {code}")
        return name

    def emit(self, expression: Expression) -> str:
        key = expression.to_string()
        cached = self._memo.get(key)
        if cached is not None:
            return cached
        code = self._emit_node(expression)
        self._memo[key] = code
        return code

    def _emit_node(self, expression: Expression) -> str:
        kind = expression.get_kind()
        _, args = expression.Unapply()
        if kind == ExpressionKind.Constant:
            return repr(float(args[0]))
        if kind == ExpressionKind.Var:
            name = self._names[args[0].get_id()]
            self._used.add(name)
            return name
        if kind in (ExpressionKind.Add, ExpressionKind.Mul):
            constant = float(args[0])
            terms = [self.emit(arg) for arg in args[1:]]
            # Drake's Jacobians leave terms such as 0 / theta^2 unsimplified: fold them away.
            if kind == ExpressionKind.Mul and (constant == 0.0 or _ZERO in terms):
                return _ZERO
            if kind == ExpressionKind.Add:
                terms = [term for term in terms if term != _ZERO]
                if not terms:
                    return repr(constant)
                if constant == 0.0 and len(terms) == 1:
                    return terms[0]
                code = " + ".join(terms) if constant == 0.0 else " + ".join([repr(constant), *terms])
            elif constant == 1.0:
                code = " * ".join(terms)
            elif constant == -1.0:
                code = "-(" + " * ".join(terms) + ")"
            else:
                code = " * ".join([repr(constant), *terms])
            return self._temporary(code)
        if kind == ExpressionKind.Div:
            numerator = self.emit(args[0])
            if numerator == _ZERO:
                return _ZERO
            return self._temporary(f"{numerator} / {self.emit(args[1])}")
        if kind == ExpressionKind.Pow:
            base = self.emit(args[0])
            exponent = args[1]
            if exponent.get_kind() == ExpressionKind.Constant:
                value = exponent.Evaluate()
                if value == 2.0:
                    return self._temporary(f"{base} * {base}")
                if value == -1.0:
                    return self._temporary(f"1.0 / {base}")
                if value == 0.5:
                    return self._temporary(f"sqrt({base})")
                if value == int(value) and abs(value) <= 8:
                    return self._temporary(f"{base} ** {int(value)}")
            return self._temporary(f"{base} ** {self.emit(exponent)}")
        if kind in _UNARY_FUNCTIONS:
            return self._temporary(f"{_UNARY_FUNCTIONS[kind]}({self.emit(args[0])})")
        if kind in _BINARY_FUNCTIONS:
            return self._temporary(f"{_BINARY_FUNCTIONS[kind]}({self.emit(args[0])}, {self.emit(args[1])})")
        raise NotImplementedError(f"derivatives: expression kind {kind} is not supported ({expression})")

    def compile(self, function_name: str, outputs: dict[str, np.ndarray], signature: str, namespace: dict):
        """Returns a function computing ``outputs`` (name -> object array of expressions)."""
        output_lines = []
        constants = {}
        result_names = []
        for output_name, array in outputs.items():
            array = np.asarray(array, dtype=object)
            result_names.append(output_name)
            if array.ndim == 0:
                entry = array[()]
                entry = entry if isinstance(entry, Expression) else Expression(float(entry))
                output_lines.append(f"    {output_name} = {self.emit(entry)}")
                continue
            template = np.zeros(array.shape)
            assignments = []
            for index in np.ndindex(array.shape):
                entry = array[index]
                if not isinstance(entry, Expression):
                    entry = Expression(float(entry))
                if entry.get_kind() == ExpressionKind.Constant:
                    template[index] = entry.Evaluate()
                    continue
                code = self.emit(entry)
                if parses_as_float(code):
                    template[index] = float(code)
                    continue
                assignments.append((index, code))
            constant_name = f"constant_{output_name}"
            constants[constant_name] = template
            if self._vectorised:
                output_lines.append(
                    f"    {output_name} = np.repeat({constant_name}[np.newaxis], samples, axis=0)"
                )
                for index, code in assignments:
                    subscript = ", ".join(str(i) for i in index)
                    output_lines.append(f"    {output_name}[:, {subscript}] = {code}")
            elif namespace is _GENERIC_NAMESPACE:
                output_lines.append(f"    {output_name} = {constant_name}.astype(object)")
                for index, code in assignments:
                    subscript = ", ".join(str(i) for i in index)
                    output_lines.append(f"    {output_name}[{subscript}] = {code}")
            else:
                literal = np.array([repr(float(value)) for value in template.reshape(-1)], dtype=object)
                for index, code in assignments:
                    literal[np.ravel_multi_index(index, array.shape)] = code
                nested = np.array(literal, dtype=object).reshape(array.shape).tolist()
                output_lines.append(f"    {output_name} = np.array({_literal(nested)})")
        header = [f"def {function_name}({signature}):"]
        if self._vectorised:
            header.append("    samples = x.shape[0]")
        body = [line for line in self._input_lines if line.split(" = ")[0].strip() in self._used]
        for array_name, code_names in self._unpacked.items():
            if any(name in self._used for name in code_names):
                targets = ", ".join(code_names) + ("," if len(code_names) == 1 else "")
                body.append(f"    {targets} = {array_name}.tolist()")
        source = "\n".join(
            header + body + self._lines + output_lines + [f"    return {', '.join(result_names)}"]
        )
        scope = dict(namespace)
        scope.update(constants)
        exec(compile(source, f"<oip_drake generated {function_name}>", "exec"), scope)
        function = scope[function_name]
        function.source = source
        return function


def _literal(nested) -> str:
    """Source of a (nested) list whose leaves are code strings."""
    if isinstance(nested, list):
        return "[" + ", ".join(_literal(item) for item in nested) + "]"
    return nested


#: The kinds of generated function: per-sample numpy arrays ("vector"), Python floats of one
#: sample ("float"), or any scalar type, AutoDiffXd and Expression included ("generic").
_NAMESPACES = {"vector": _VECTOR_NAMESPACE, "float": _FLOAT_NAMESPACE, "generic": _GENERIC_NAMESPACE}


def _compile(function_name: str, inputs: dict[str, np.ndarray], outputs: dict[str, np.ndarray], kind: str):
    """The function ``function_name(<inputs' names>)`` of the given ``kind`` (see :data:`_NAMESPACES`)
    returning the symbolic ``outputs`` of the symbolic ``inputs``."""
    compiler = _Compiler(inputs, vectorised=kind == "vector", float_inputs=kind != "generic")
    return compiler.compile(function_name, outputs, ", ".join(inputs), _NAMESPACES[kind])


@dataclass
class StageFirstOrder:
    """First-order data along a trajectory of N stages (arrays lead with the stage index).

    Args:
        cost: the running cost of each stage (N,).
        F: dF/dx (N, n, n).
        G: dF/du (N, n, m).
        l_x: the running cost's gradient in x (N, n).
        l_u: the running cost's gradient in u (N, m).
        next_state: F(x_k, u_k) of each stage (N, n), when evaluated.
    """

    cost: np.ndarray  # (N,)
    F: np.ndarray  # (N, n, n)
    G: np.ndarray  # (N, n, m)
    l_x: np.ndarray  # (N, n)
    l_u: np.ndarray  # (N, m)
    next_state: np.ndarray | None = None  # (N, n): F(x_k, u_k)


class ModelDerivatives:
    """Compiled evaluators of a model's discrete dynamics, costs and derivatives at one dt.

    Obtain instances with :func:`derivatives_for`, which caches them per model and dt.
    Trajectory arguments: ``x`` (N, n), ``u`` (N, m), ``lam`` (N, n) (the costate of the *next*
    state, lambda_{k+1}, for stage k), ``theta`` (s,).
    """

    def __init__(self, model: ControlModel, dt: float):
        check_model(model, dt)
        self.model = model
        self.dt = float(dt)
        n, m, s = model.state_size, model.input_size, model.parameter_size
        self.state_size, self.input_size, self.parameter_size = n, m, s
        x = MakeVectorVariable(n, "x")
        u = MakeVectorVariable(m, "u")
        lam = MakeVectorVariable(n, "lam")
        theta = MakeVectorVariable(s, "theta")
        xe, ue, lame, thetae = (np.array([Expression(v) for v in vs]) for vs in (x, u, lam, theta))

        # numpy's object loops over Drake scalars raise spurious floating-point flags.
        with np.errstate(invalid="ignore"):
            self._derive(model, x, u, lam, theta, xe, ue, lame, thetae)

    def _derive(self, model, x, u, lam, theta, xe, ue, lame, thetae) -> None:
        n = model.state_size
        step = _as_expressions(model.discrete_dynamics(xe, ue, thetae, self.dt))
        if step.shape != (n,):
            raise ValueError(
                f"model {model.name}: discrete_dynamics returned shape {step.shape}, expected ({n},)"
            )
        running = _as_expressions(np.array([model.running_cost(xe, ue, thetae)]))
        final = _as_expressions(np.array([model.final_cost(xe, thetae)]))

        F = Jacobian(step, x)
        G = Jacobian(step, u)
        E = Jacobian(step, theta)
        l_x = Jacobian(running, x)[0]
        l_u = Jacobian(running, u)[0]
        H_x = l_x + F.T.dot(lame)
        H_u = l_u + G.T.dot(lame)
        H_xx = Jacobian(H_x, x)
        H_xu = Jacobian(H_x, u)
        H_uu = Jacobian(H_u, u)
        H_xtheta = Jacobian(H_x, theta)
        H_utheta = Jacobian(H_u, theta)
        h_x = Jacobian(final, x)[0]
        h_xx = Jacobian(h_x, x)
        h_xtheta = Jacobian(h_x, theta)

        self.symbolic = dict(
            step=step, running=running, final=final, F=F, G=G, E=E, l_x=l_x, l_u=l_u,
            H_x=H_x, H_u=H_u, H_xx=H_xx, H_xu=H_xu, H_uu=H_uu, H_xtheta=H_xtheta,
            H_utheta=H_utheta, h_x=h_x, h_xx=h_xx, h_xtheta=h_xtheta,
        )  # fmt: skip
        self.variables = dict(x=x, u=u, lam=lam, theta=theta)
        sample_inputs = dict(x=x, u=u, theta=theta)
        costate_inputs = dict(x=x, u=u, lam=lam, theta=theta)
        final_inputs = dict(x=x, theta=theta)

        self._step = _compile("step", sample_inputs, dict(x_next=step), "float")
        self._running_cost = _compile("running_cost", sample_inputs, dict(cost=running[0]), "vector")
        self._first_order = _compile(
            "first_order",
            sample_inputs,
            dict(cost=running[0], F=F, G=G, l_x=l_x, l_u=l_u, x_next=step),
            "vector",
        )
        self._hessians = _compile("hessians", costate_inputs, dict(H_xx=H_xx, H_xu=H_xu, H_uu=H_uu), "vector")
        self._parameter_terms = _compile(
            "parameter_terms", costate_inputs, dict(E=E, H_xtheta=H_xtheta, H_utheta=H_utheta), "vector"
        )
        self._final = _compile(
            "final", final_inputs, dict(h=final[0], h_x=h_x, h_xx=h_xx, h_xtheta=h_xtheta), "float"
        )
        # The value alone, for the line search's costs (with the derivatives it costs 6-10x more).
        self._final_cost = _compile("final_cost", final_inputs, dict(h=final[0]), "float")
        self._generic_gradients = _compile(
            "generic_gradients", costate_inputs, dict(H_x=H_x, H_u=H_u), "generic"
        )
        self._generic_final_gradient = _compile(
            "generic_final_gradient", final_inputs, dict(h_x=h_x), "generic"
        )

    # --- evaluators used by the solvers -----------------------------------------------------

    def step(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """One step of the discrete dynamics for a single state ``x`` and input ``u`` under ``theta``
        (fast Python-float path). Where Python's float arithmetic raises (``math.sin(inf)``, a
        division by zero), the result is NaN, as numpy's would be."""
        try:
            return self._step(x, u, theta)
        except (ArithmeticError, ValueError):
            return np.full(self.state_size, np.nan)

    def running_cost(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> np.ndarray:
        """The running cost of each stage (N,) of the trajectory ``x``, ``u`` under ``theta``."""
        return np.broadcast_to(self._running_cost(x, u, theta), (x.shape[0],))

    def first_order(self, x: np.ndarray, u: np.ndarray, theta: np.ndarray) -> StageFirstOrder:
        """Costs, dynamics Jacobians, cost gradients and next states of each stage of ``x``, ``u``
        under ``theta``."""
        cost, F, G, l_x, l_u, x_next = self._first_order(x, u, theta)
        return StageFirstOrder(np.broadcast_to(cost, (x.shape[0],)), F, G, l_x, l_u, x_next)

    def hessians(self, x, u, lam, theta):
        """(H_xx, H_xu, H_uu) per stage of ``x``, ``u`` under ``theta``, with ``lam[k]`` = lambda_{k+1}."""
        return self._hessians(x, u, lam, theta)

    def parameter_terms(self, x, u, lam, theta):
        """(E, H_xtheta, H_utheta) per stage of ``x``, ``u`` under ``theta``, with ``lam[k]`` =
        lambda_{k+1}."""
        return self._parameter_terms(x, u, lam, theta)

    def final(self, x: np.ndarray, theta: np.ndarray):
        """(h, h_x, h_xx, h_xtheta) at the final state ``x`` (n,) under ``theta``; NaN where
        Python's float arithmetic raises."""
        try:
            h, h_x, h_xx, h_xtheta = self._final(x, theta)
        except (ArithmeticError, ValueError):
            n, s = self.state_size, self.parameter_size
            return float("nan"), np.full(n, np.nan), np.full((n, n), np.nan), np.full((n, s), np.nan)
        return float(h), h_x, h_xx, h_xtheta

    def final_cost(self, x: np.ndarray, theta: np.ndarray) -> float:
        """h at the final state ``x`` (n,) under ``theta``; NaN where Python's float arithmetic
        raises."""
        try:
            return float(self._final_cost(x, theta))
        except (ArithmeticError, ValueError):
            return float("nan")

    def hamiltonian_gradients(self, x, u, lam, theta):
        """(H_x, H_u) at one stage ``x``, ``u``, ``lam``, ``theta``, for any scalar type (used with
        AutoDiffXd in cross-checks)."""
        return self._generic_gradients(x, u, lam, theta)

    def final_gradient(self, x, theta):
        """h_x at the final state ``x`` under ``theta``, for any scalar type."""
        return self._generic_final_gradient(x, theta)


def _as_expressions(array) -> np.ndarray:
    array = np.asarray(array, dtype=object).reshape(-1)
    return np.array([entry if isinstance(entry, Expression) else Expression(float(entry)) for entry in array])


_CACHE: dict[tuple, ModelDerivatives] = {}
_CACHE_LOCK = threading.Lock()


def model_cache_key(model: ControlModel) -> tuple:
    """Identifies a model's equations: its class object and its constructor attributes.

    The key holds the class itself, not its name: a class defined again under the same name
    (a notebook cell run after an edit) is a new class, so its equations are derived afresh.
    A model whose attributes do not describe its equations by value (e.g. one holding a Drake
    system, whose repr is an address) gives its own key through ``derivatives_cache_key()``.
    """
    custom = getattr(model, "derivatives_cache_key", None)
    if custom is not None:
        return (type(model), custom())
    attributes = tuple(sorted((key, repr(value)) for key, value in vars(model).items()))
    return (type(model), attributes)


def derivatives_for(model: ControlModel, dt: float) -> ModelDerivatives:
    """Returns the compiled derivatives of ``model`` at ``dt``, deriving them once per process."""
    key = (model_cache_key(model), float(dt))
    with _CACHE_LOCK:
        derivatives = _CACHE.get(key)
        if derivatives is None:
            derivatives = ModelDerivatives(model, dt)
            _CACHE[key] = derivatives
    return derivatives


class AutoDiffDerivatives:
    """The same quantities as :class:`ModelDerivatives`, computed with ``AutoDiffXd``.

    First derivatives come straight from the model code. Second derivatives are AutoDiffXd
    Jacobians of the Hamiltonian gradients, which themselves come from the symbolic derivation
    (AutoDiffXd is first order only); tests compare them with finite differences as well.

    Args:
        model: the model.
        dt: the sample period (s).
    """

    def __init__(self, model: ControlModel, dt: float):
        self.model = model
        self.dt = float(dt)
        self.symbolic = derivatives_for(model, dt)

    def _split(self, values, sizes):
        out, start = [], 0
        for size in sizes:
            out.append(values[start : start + size])
            start += size
        return out

    def stage(self, x, u, lam, theta) -> dict[str, np.ndarray]:
        """F, G, E, l_x, l_u and the Hamiltonian Hessians at one stage ``x``, ``u``, ``lam``, ``theta``."""
        # numpy's object loops over AutoDiffXd raise spurious floating-point flags.
        with np.errstate(invalid="ignore"):
            return self._stage(x, u, lam, theta)

    def _stage(self, x, u, lam, theta) -> dict[str, np.ndarray]:
        model = self.model
        n, m, s = model.state_size, model.input_size, model.parameter_size
        z = InitializeAutoDiff(np.concatenate([x, u, theta])).reshape(-1)
        xa, ua, ta = self._split(z, (n, m, s))
        step = np.asarray(model.discrete_dynamics(xa, ua, ta, self.dt), dtype=object)
        jac = ExtractGradient(step)
        running = model.running_cost(xa, ua, ta)
        running_gradient = np.asarray(running.derivatives())
        out = dict(
            step=ExtractValue(step).reshape(-1),
            F=jac[:, :n], G=jac[:, n : n + m], E=jac[:, n + m :],
            l_x=running_gradient[:n], l_u=running_gradient[n : n + m],
        )  # fmt: skip
        lam_a = np.array([AutoDiffXd(value) for value in lam])
        H_x, H_u = self.symbolic.hamiltonian_gradients(xa, ua, lam_a, ta)
        jac_x = ExtractGradient(np.asarray(H_x, dtype=object))
        jac_u = ExtractGradient(np.asarray(H_u, dtype=object))
        out.update(
            H_xx=jac_x[:, :n], H_xu=jac_x[:, n : n + m], H_uu=jac_u[:, n : n + m],
            H_xtheta=jac_x[:, n + m :], H_utheta=jac_u[:, n + m :],
        )  # fmt: skip
        return out

    def final(self, x, theta) -> dict[str, np.ndarray]:
        """h and its derivatives at the final state ``x`` under ``theta``."""
        with np.errstate(invalid="ignore"):
            return self._final(x, theta)

    def _final(self, x, theta) -> dict[str, np.ndarray]:
        model = self.model
        n = model.state_size
        z = InitializeAutoDiff(np.concatenate([x, theta])).reshape(-1)
        xa, ta = z[:n], z[n:]
        h = model.final_cost(xa, ta)
        h_x_direct = np.asarray(h.derivatives())[:n]
        h_x = np.asarray(self.symbolic.final_gradient(xa, ta), dtype=object)
        jac = ExtractGradient(h_x)
        return dict(h=h.value(), h_x=h_x_direct, h_xx=jac[:, :n], h_xtheta=jac[:, n:])
