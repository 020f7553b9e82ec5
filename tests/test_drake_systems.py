"""The estimator on Drake's own systems: the adapter, its derivatives, the shipped scenarios."""

import runpy
from pathlib import Path

import numpy as np
import pytest
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff
from pydrake.examples import AcrobotPlant
from pydrake.systems.framework import LeafSystem

from oip_drake.derivatives import derivatives_for, model_cache_key
from oip_drake.diagrams import build_intention_prediction_diagram, logged, run_to_end, simulate
from oip_drake.models import DrakeSystemError, from_drake_system, get_model
from oip_drake.scenarios import load_scenario
from oip_drake.systems.plant import get_plant_parameters

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "examples" / "scenarios"
ARM = runpy.run_path(str(ROOT / "examples" / "own_multibody_plant.py"))


def arm_model():
    return from_drake_system(
        ARM["two_link_arm"](),
        name="two-link-arm",
        goal_state_indices=(0, 1),
        final_blocks={"w_q": ((0, 1), 10.0), "w_v": ((2, 3), 1.0)},
        velocity_state_indices=(2, 3),
    )


def autodiff_jacobians(model, x, u, p):
    """d f / d(x, u, p) of the Drake system itself, in AutoDiffXd (no symbolic layer)."""
    system = model.system.ToAutoDiffXd()
    context = system.CreateDefaultContext()
    n, m = x.size, u.size
    z = InitializeAutoDiff(np.concatenate([x, u, p])).reshape(-1)
    for (group, index), value in zip(model._parameter_entries, z[n + m :], strict=True):
        context.get_mutable_numeric_parameter(group).SetAtIndex(index, value)
    system.GetInputPort(model.input_port_name).FixValue(context, z[n : n + m])
    context.SetContinuousState(z[:n])
    f = system.EvalTimeDerivatives(context).CopyToVector()
    jacobian = ExtractGradient(np.asarray(f, dtype=object))
    return jacobian[:, :n], jacobian[:, n : n + m], jacobian[:, n + m :]


@pytest.mark.parametrize("name", ["drake-quadrotor", "drake-acrobot", "two-link-arm"])
def test_adapter_derivatives_match_autodiff_of_the_drake_system(name):
    model = arm_model() if name == "two-link-arm" else get_model(name)
    dt = 0.05
    derivatives = derivatives_for(model, dt)
    rng = np.random.default_rng(4)
    n, m = model.state_size, model.input_size
    theta = model.default_theta()
    dynamics = model.parameter_layout.slices["dynamics"]
    theta[dynamics] *= 1 + 0.2 * rng.uniform(-1, 1, theta[dynamics].size)
    for _ in range(3):
        x = 0.5 * rng.normal(size=n)
        u = rng.normal(size=m)
        f_x, f_u, f_p = autodiff_jacobians(model, x, u, theta[dynamics])
        first = derivatives.first_order(x[np.newaxis], u[np.newaxis], theta)
        E, _, _ = derivatives.parameter_terms(x[np.newaxis], u[np.newaxis], np.zeros((1, n)), theta)
        np.testing.assert_allclose(first.F[0], np.eye(n) + dt * f_x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(first.G[0], dt * f_u, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(E[0][:, dynamics], dt * f_p, rtol=1e-10, atol=1e-12)
        # The compiled step equals the Drake system's own Euler step.
        system = model.system
        context = system.CreateDefaultContext()
        for (group, index), value in zip(model._parameter_entries, theta[dynamics], strict=True):
            context.get_mutable_numeric_parameter(group).SetAtIndex(index, value)
        system.GetInputPort(model.input_port_name).FixValue(context, u)
        context.SetContinuousState(x)
        euler = x + dt * system.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_allclose(derivatives.step(x, u, theta), euler, rtol=1e-12, atol=1e-12)
    if name == "two-link-arm":
        # Manipulator equations: the multibody example has at least one nonzero Coriolis term.
        assert np.abs(f_x[2:, 2:]).max() > 1e-3


@pytest.mark.parametrize("name", ["drake-quadrotor", "drake-acrobot"])
def test_shipped_drake_scenarios_find_their_goal(name):
    scenario = load_scenario(SCENARIOS / f"{name}.json")
    results = simulate(scenario)
    skipped = np.mean([status.startswith("skipped") for status in results.status[1:]])
    assert results.goal_position_error[-1] <= 1e-2
    assert skipped <= 0.05
    assert results.goal_position_error[0] > 0.5  # the estimate moved from a wrong first guess


def test_the_plant_is_the_drake_system_and_takes_the_scenarios_parameters():
    scenario = load_scenario(SCENARIOS / "drake-acrobot.json")
    model = scenario.model_instance()
    true_theta = model.default_theta()
    dynamics = model.parameter_layout.slices["dynamics"]
    true_theta[dynamics] = [1.1, 0.9, 1.2, 0.6, 0.8]
    scenario = scenario.with_overrides(horizon=6, true_theta=tuple(true_theta))
    handles = build_intention_prediction_diagram(scenario)
    # Drake's discretisation of the AcrobotPlant itself (not a copy of its equations).
    assert "DiscreteTimeSystem" in handles.plant.GetSystemType()
    assert handles.plant.HasInputPort("elbow_torque") and handles.plant.HasOutputPort("acrobot_state")
    context = handles.create_context()
    plant_context = handles.plant.GetMyContextFromRoot(context)
    np.testing.assert_array_equal(
        get_plant_parameters(model, handles.plant, plant_context), true_theta[dynamics]
    )
    # The Drake plant's steps equal the model's Euler steps along the run.
    context = run_to_end(handles, 6, context)
    states = logged(handles, context, "true_state", 6)
    derivatives = derivatives_for(model, scenario.dt)
    agent = handles.agent.get_plan(handles.agent.GetMyContextFromRoot(context))
    for k in range(5):
        np.testing.assert_allclose(
            derivatives.step(states[k], agent.controls[k], true_theta), states[k + 1], rtol=0, atol=1e-12
        )


def acrobot(**kwargs):
    arguments = dict(
        name="drake-acrobot",
        parameters={"m1": (0, 0), "m2": (0, 1), "l1": (0, 2), "lc1": (0, 4), "lc2": (0, 5)},
        goal_state_indices=(0, 1),
        final_blocks={"w_q": ((0, 1), 10.0), "w_qdot": ((2, 3), 1.0)},
        velocity_state_indices=(2, 3),
    )
    arguments.update(kwargs)
    return from_drake_system(AcrobotPlant(), **arguments)


def test_cache_key_is_by_value():
    key = model_cache_key(get_model("drake-acrobot"))
    assert "0x" not in repr(key)
    # Another instance of the same system and cost: the same equations, derived once.
    assert model_cache_key(acrobot()) == key
    # Anything that changes the equations changes the key.
    assert model_cache_key(acrobot(parameters={"m1": (0, 0)})) != key
    assert model_cache_key(acrobot(final_reference=[0.0, 0.0, 1.0, 0.0])) != key
    assert model_cache_key(acrobot(final_blocks={"w_q": ((0, 1), 10.0)})) != key
    assert model_cache_key(arm_model()) != key


class PythonPendulum(LeafSystem):
    """A Python system without scalar conversion."""

    def __init__(self, output_name="state"):
        LeafSystem.__init__(self)
        self.DeclareContinuousState(2)
        self.DeclareVectorInputPort("torque", 1)
        self.DeclareVectorOutputPort(output_name, 2, self._output)

    def _output(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector()
        u = self.get_input_port().Eval(context)
        derivatives.get_mutable_vector().SetFromVector([x[1], -np.sin(x[0]) + u[0]])


def test_a_system_without_symbolic_conversion_is_refused_with_its_name_and_the_reason():
    system = PythonPendulum()
    system.set_name("my_pendulum")
    with pytest.raises(DrakeSystemError, match=r"'my_pendulum' \(PythonPendulum\).*ToSymbolic"):
        from_drake_system(system, name="pendulum", goal_state_indices=(0,), final_blocks={"w": ((0,), 1.0)})
    # The conversion is checked first: a port name the adapter cannot guess is not the problem.
    with pytest.raises(DrakeSystemError, match="ToSymbolic"):
        from_drake_system(
            PythonPendulum("y"), name="p", goal_state_indices=(0,), final_blocks={"w": ((0,), 1.0)}
        )


def test_an_unfinalized_multibody_plant_is_refused_with_the_reason():
    from pydrake.multibody.plant import MultibodyPlant

    with pytest.raises(DrakeSystemError, match=r"\(MultibodyPlant\) is not finalized; call Finalize\(\)"):
        from_drake_system(
            MultibodyPlant(0.0), name="m", goal_state_indices=(0,), final_blocks={"w": ((0,), 1.0)}
        )


def test_bad_parameter_entries_are_refused():
    with pytest.raises(DrakeSystemError, match="no such numeric parameter"):
        from_drake_system(
            AcrobotPlant(), name="a", parameters={"mass": (0, 99)}, goal_state_indices=(0, 1),
            final_blocks={"w_q": ((0, 1), 1.0)},
        )  # fmt: skip


def test_a_discrete_system_uses_its_own_update():
    from pydrake.systems.primitives import LinearSystem

    system = LinearSystem(
        A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=np.eye(2), D=np.zeros((2, 1)), time_period=0.1
    )
    model = from_drake_system(
        system, name="double-integrator", goal_state_indices=(0,), final_blocks={"w_p": ((0,), 10.0)},
        state_output_port="y0",
    )  # fmt: skip
    with pytest.raises(DrakeSystemError, match=r"has output ports \['y0'\].*state_output_port="):
        from_drake_system(system, name="d", goal_state_indices=(0,), final_blocks={"w_p": ((0,), 10.0)})
    step = derivatives_for(model, 0.1).step(np.array([1.0, 2.0]), np.array([3.0]), model.default_theta())
    np.testing.assert_allclose(step, [1.2, 2.3])
    with pytest.raises(ValueError, match=r"every 0\.1 s"):
        model.discrete_dynamics(np.zeros(2), np.zeros(1), model.default_theta(), 0.2)
