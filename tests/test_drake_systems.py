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
    with pytest.raises(
        DrakeSystemError, match=r"'my_pendulum' \(PythonPendulum\).*ToSymbolic.*TemplateSystem"
    ):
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


def test_a_python_template_system_adapts_and_simulates_with_its_own_port_names():
    from pydrake.systems.framework import LeafSystem_
    from pydrake.systems.scalar_conversion import TemplateSystem

    from oip_drake.models import register_model
    from oip_drake.scenarios import Scenario

    @TemplateSystem.define("TemplatePendulum_")
    def TemplatePendulum_(T):
        class Impl(LeafSystem_[T]):
            def _construct(self, converter=None):
                LeafSystem_[T].__init__(self, converter)
                self.DeclareVectorInputPort("torque", 1)
                self.DeclareStateOutputPort("state", self.DeclareContinuousState(2))

            def _construct_copy(self, other, converter=None):
                Impl._construct(self, converter=converter)

            def DoCalcTimeDerivatives(self, context, derivatives):
                x = context.get_continuous_state_vector().CopyToVector()
                u = self.get_input_port(0).Eval(context)
                derivatives.get_mutable_vector().SetFromVector([x[1], -9.81 * np.sin(x[0]) + u[0]])

        return Impl

    model = from_drake_system(
        TemplatePendulum_[None](), name="template-pendulum", goal_state_indices=(0,),
        final_blocks={"w_q": ((0,), 10.0), "w_v": ((1,), 1.0)}, velocity_state_indices=(1,),
    )  # fmt: skip
    plant = model.make_plant(0.05)
    assert plant.get_input_port(0).get_name() == "torque"
    assert plant.get_output_port(0).get_name() == "state"
    register_model("template-pendulum", lambda: model)
    scenario = Scenario(
        name="p", model="template-pendulum", dt=0.05, horizon=20, memory=8, goal_schedule=[(0, (0.5,))],
        filter={"P0": 1e-7, "P0_goal_position": 1e-2, "R": 1e-7},
    )  # fmt: skip
    results = simulate(scenario)
    assert set(results.status[1:]) == {"updated"}
    assert results.goal_error[-1] < 1e-6 < results.goal_error[0]


def _arm_plant(time_step=0.0, urdf=None):
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(time_step=time_step)
    Parser(plant).AddModelsFromString(urdf or ARM["ARM_URDF"], "urdf")
    plant.Finalize()
    return plant


def test_what_the_manipulator_equations_leave_out_is_refused():
    arm = dict(name="a", goal_state_indices=(0, 1), final_blocks={"w_q": ((0, 1), 10.0)})
    damped = ARM["ARM_URDF"].replace(
        '<axis xyz="0 1 0"/>\n  </joint>', '<axis xyz="0 1 0"/><dynamics damping="5.0"/>\n  </joint>'
    )
    assert damped != ARM["ARM_URDF"]
    with pytest.raises(DrakeSystemError, match=r"joint damping on \['shoulder', 'elbow'\]"):
        from_drake_system(_arm_plant(urdf=damped), **arm)
    with pytest.raises(DrakeSystemError, match=r"discrete MultibodyPlant \(time_step 0\.05\).*time_step=0"):
        from_drake_system(_arm_plant(0.05), **arm)
    from_drake_system(_arm_plant(), **arm)


def test_contact_and_a_diagram_around_a_multibody_plant_are_refused_with_what_to_do():
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    arm = dict(name="a", goal_state_indices=(0, 1), final_blocks={"w_q": ((0, 1), 10.0)})
    box = '<geometry><box size="0.05 0.05 1"/></geometry>'

    def registered(element):
        """The arm registered with a SceneGraph, with ``element`` on its lower link."""
        urdf = ARM["ARM_URDF"].replace('<link name="lower">', f'<link name="lower">\n    {element}')
        assert urdf != ARM["ARM_URDF"]
        builder = DiagramBuilder()
        plant, _ = AddMultibodyPlantSceneGraph(builder, 0.0)
        Parser(plant).AddModelsFromString(urdf, "urdf")
        plant.Finalize()
        return builder, plant

    _, plant = registered(f"<collision>{box}</collision>")
    with pytest.raises(DrakeSystemError, match=r"collision geometry \(1 element\); contact forces.*visual"):
        from_drake_system(plant, **arm)
    builder, plant = registered(f"<visual>{box}</visual>")
    from_drake_system(plant, **arm)  # visual geometry changes no equation
    builder.ExportInput(plant.get_actuation_input_port(), "actuation")
    builder.ExportOutput(plant.get_state_output_port(), "state")
    diagram = builder.Build()
    with pytest.raises(
        DrakeSystemError, match="is a Diagram holding a MultibodyPlant 'plant'; pass the plant itself"
    ):
        from_drake_system(diagram, **arm)


def test_a_discrete_update_with_an_offset_is_refused():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ZeroOrderHold

    builder = DiagramBuilder()
    hold = builder.AddSystem(ZeroOrderHold(period_sec=0.1, vector_size=2, offset_sec=0.05))
    builder.ExportInput(hold.get_input_port(), "u")
    builder.ExportOutput(hold.get_output_port(), "state")
    with pytest.raises(DrakeSystemError, match=r"offset of 0\.05 s.*offset 0"):
        from_drake_system(builder.Build(), name="d", goal_state_indices=(0,), final_blocks={"w": ((0,), 1.0)})


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (dict(initial_state=[0.1, 0.2]), r"initial_state: expected 4 finite numbers"),
        (dict(initial_state=[[0.1, 0.2], [0.3, 0.4]]), r"initial_state: expected 4 finite numbers"),
        (dict(initial_state=[0.1, 0.2, np.nan, 0.0]), r"initial_state: expected 4 finite numbers"),
        (
            dict(velocity_state_indices=(0, 1)),
            r"velocity_state_indices: expected entries other than the positions",
        ),
        (dict(nominal_input=[0.0, 1.0]), r"nominal_input: expected 1 finite numbers"),
        (dict(goal_guess=[1.0]), r"goal_guess: expected 2 finite numbers"),
        (dict(final_reference=[1.0] * 6), r"final_reference: expected 4 finite numbers"),
        (dict(velocity_state_indices=(7, 9)), r"velocity_state_indices: expected distinct state indices"),
        (dict(velocity_state_indices=(2,)), r"velocity_state_indices: expected one per position entry"),
        (dict(input_port="nope"), r"has no input port 'nope' \(input ports: \['elbow_torque'\]\)"),
        (dict(state_output_port="nope"), r"has no output port 'nope' \(output ports: \['acrobot_state'\]\)"),
        (dict(parameters={"m1": (0,)}), r"parameter 'm1' = \(0,\): expected a pair"),
        (dict(name=""), r"name: expected a non-empty string"),
        (dict(final_blocks={}), r"final_blocks: expected at least one block"),
        (dict(final_blocks={"w_q": (0, 1)}), r"final_blocks\['w_q'\]: expected \(state indices, weight\)"),
        (dict(final_blocks={"w_q": ((0, 1), -10.0)}), r"final_blocks\['w_q'\] weight: expected a positive"),
        (dict(final_blocks={"w_q": ((0, 1), np.nan)}), r"final_blocks\['w_q'\] weight: expected a positive"),
        (dict(input_weight=0.0), r"input_weight: expected a positive number"),
        (dict(input_weight=float("nan")), r"input_weight: expected a positive number"),
        (dict(parameters={"m1": (0, 0), "mass": (0, 0)}), r"two labels name the same numeric parameter"),
        (dict(parameters={"w_q": (0, 0)}), r"expected distinct labels .* got \['w_q'\]"),
        (dict(parameters={"w_u": (0, 0)}), r"expected distinct labels .* got \['w_u'\]"),
    ],
)
def test_bad_adapter_arguments_are_refused_with_their_name(arguments, message):
    with pytest.raises(ValueError, match=message):
        acrobot(**arguments)


def test_an_output_port_that_is_not_the_state_is_refused():
    from pydrake.systems.primitives import LinearSystem

    system = LinearSystem(
        A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=[[1.0, 0.0]], D=[[0.0]], time_period=0.1
    )
    with pytest.raises(DrakeSystemError, match=r"output port 'y0' .* is not the state: the system has 2"):
        from_drake_system(
            system, name="d", goal_state_indices=(0,), final_blocks={"w": ((0,), 1.0)}, state_output_port="y0"
        )
    # The right size, but not the state: the entries swapped.
    swapped = LinearSystem(
        A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=[[0.0, 1.0], [1.0, 0.0]], D=[[0.0], [0.0]],
        time_period=0.1,
    )  # fmt: skip
    with pytest.raises(DrakeSystemError, match=r"output port 'y0' .* is not the state"):
        from_drake_system(
            swapped,
            name="d",
            goal_state_indices=(0,),
            final_blocks={"w": ((0,), 1.0)},
            state_output_port="y0",
        )


def test_make_plant_refuses_defaults_a_drake_system_cannot_take():
    """A Drake system's copy keeps the system's own defaults: a start state or parameters given
    to make_plant are refused (they were ignored), and set in the Context instead."""
    from oip_drake.systems import make_plant, set_plant_parameters, set_plant_state

    model = acrobot(initial_state=[0.3, 0.0, 0.0, 0.0])
    for arguments in (dict(initial_state=[0.5, 0.0, 0.0, 0.0]), dict(dynamics_parameters=np.ones(5))):
        with pytest.raises(ValueError, match=r"copy of its Drake system.*set_plant_state"):
            make_plant(model, 0.05, **arguments)
    plant = make_plant(model, 0.05)
    context = plant.CreateDefaultContext()
    set_plant_state(model, plant, context, [0.5, 0.1, 0.0, 0.0])
    set_plant_parameters(model, plant, context, [1.1, 1.2, 1.3, 0.4, 0.6])
    np.testing.assert_array_equal(context.get_discrete_state_vector().CopyToVector(), [0.5, 0.1, 0.0, 0.0])
    np.testing.assert_array_equal(get_plant_parameters(model, plant, context), [1.1, 1.2, 1.3, 0.4, 0.6])


def test_a_discrete_system_refuses_another_period_by_the_name_dt():
    from pydrake.systems.primitives import LinearSystem

    system = LinearSystem(
        A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], C=np.eye(2), D=np.zeros((2, 1)), time_period=0.1
    )
    model = from_drake_system(
        system, name="d", goal_state_indices=(0,), final_blocks={"w_p": ((0,), 10.0)}, state_output_port="y0"
    )
    with pytest.raises(
        ValueError, match=r"^dt: model 'd' is a discrete-time system that updates every 0\.1 s"
    ):
        model.make_plant(0.05)
    model.make_plant(0.1)


def test_pdp_of_an_adapted_multibody_plant_matches_finite_differences():
    """PDP's dx/dtheta on the two-link arm (a MultibodyPlant's manipulator equations: mass matrix,
    Coriolis and gravity terms) against central differences of re-solved OCPs."""
    from test_pdp import TIGHT, _finite_difference_sensitivity

    from oip_drake.ocp import NewtonOCPSolver
    from oip_drake.pdp import solution_sensitivity

    model = arm_model()
    solver = NewtonOCPSolver(model, 0.05, TIGHT)
    theta = model.theta_with_goal(model.default_theta(), [0.9, -0.6])
    x0 = model.default_initial_state()
    base = solver.solve(theta, x0, 20)
    assert base.converged
    pdp = solution_sensitivity(solver.derivatives, base, theta).state
    fd = _finite_difference_sensitivity(solver, theta, x0, 20, base)
    norms = np.linalg.norm(pdp.reshape(-1, theta.shape[0]), axis=0)
    assert np.all(norms > 1e-6 * norms.max()), norms
    for j in range(theta.shape[0]):
        error = np.linalg.norm(fd[..., j] - pdp[..., j]) / norms[j]
        assert error <= 1e-5, (model.parameter_layout.labels[j], error)
