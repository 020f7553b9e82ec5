"""A user's own ControlModel: mistakes in it are reported by name before anything is derived,
and the parts a model may leave empty work."""

import numpy as np
import pytest

from oip_drake.estimator import FilterSettings, ShiftingHorizonEstimator
from oip_drake.model import ControlModel, ParameterBlock, ParameterLayout, check_model
from oip_drake.models import get_model, register_model
from oip_drake.models.point_mass import PlanarPointMass
from oip_drake.ocp import NewtonOCPSolver
from oip_drake.systems import GoalSwitchingAgent, ModelPlant


def point_mass_with(**attributes):
    """The point mass with some class attributes or methods replaced (a user's mistake)."""
    return type("EditedPointMass", (PlanarPointMass,), attributes)()


MISTAKES = [
    (
        "final features",
        dict(final_features=lambda self, x, goal: np.array([x[0] - goal[0]])),
        "final_features returned 1 entries",
    ),
    (
        "running features",
        dict(running_features=lambda self, x, u, goal: np.array([u[0], u[1]])),
        "running_features returned 2",
    ),
    (
        "dynamics size",
        dict(continuous_dynamics=lambda self, x, u, p: x[:3]),
        "continuous_dynamics at the default",
    ),
    ("goal position index", dict(goal_position_indices=(0, 5)), "goal_position_indices"),
    ("position state index", dict(position_state_indices=(0, 9)), "position_state_indices"),
    ("position count", dict(position_state_indices=(0,)), "position_state_indices: expected one state entry"),
    ("velocity count", dict(velocity_state_indices=(3,)), "velocity_state_indices"),
    ("velocity is a position", dict(velocity_state_indices=(0, 2)), "velocity_state_indices"),
    ("repeated index", dict(position_state_indices=(0, 0)), "position_state_indices"),
    ("index type", dict(position_state_indices=(0, 1.0)), "position_state_indices"),
    ("default theta size", dict(default_theta=lambda self: np.ones(4)), "default_theta()"),
    (
        "default state NaN",
        dict(default_initial_state=lambda self: np.full(4, np.nan)),
        "default_initial_state()",
    ),
    ("nominal input size", dict(nominal_input=lambda self, theta: np.zeros(3)), "nominal_input()"),
    ("name", dict(name=""), "name"),
    ("state names", dict(state_names=()), "state_names"),
    ("port name", dict(input_port_name=None), "input_port_name"),
    (
        "unmeasured variance size",
        dict(unmeasured_start_variance=lambda self: np.ones(2)),
        "unmeasured_start_variance(): expected 4 numbers",
    ),
    (
        "unmeasured variance sign",
        dict(unmeasured_start_variance=lambda self: np.array([1.0, 1.0, 0.0, 1.0])),
        "unmeasured_start_variance(): expected positive variances",
    ),
    (
        "unmeasured variance type",
        dict(unmeasured_start_variance=lambda self: ["1"] * 4),
        "unmeasured_start_variance(): expected 4 numbers",
    ),
    ("horizon limit", dict(max_horizon_seconds=0.0), "max_horizon_seconds: expected None or a positive"),
]


@pytest.mark.parametrize("attributes, message", [case[1:] for case in MISTAKES], ids=[c[0] for c in MISTAKES])
def test_a_mistake_in_a_model_is_named_by_every_entry_point(attributes, message):
    model = point_mass_with(**attributes)
    theta = PlanarPointMass().default_theta()
    entry_points = [
        lambda: check_model(model, 0.1),
        lambda: NewtonOCPSolver(model, 0.1),
        lambda: GoalSwitchingAgent(model, 0.1, 20, theta, [(0, (1.0, 1.0))]),
        lambda: ModelPlant(model, 0.1),
        lambda: ShiftingHorizonEstimator(
            model,
            dt=0.1,
            horizon=20,
            memory=5,
            initial_theta=theta,
            filter_settings=FilterSettings(np.eye(9), np.eye(4)),
        ),
    ]
    for call in entry_points:
        with pytest.raises(ValueError) as raised:
            call()
        assert message in str(raised.value), str(raised.value)


def test_the_shipped_models_pass_the_check():
    from oip_drake.models import model_names

    for name in model_names():
        model = get_model(name)
        check_model(model, 0.05 if name == "drake-acrobot" else 0.1)


class MassWithoutRunningWeights(PlanarPointMass):
    """The point mass with an empty running-weights block and the default weighted-sum costs."""

    parameter_layout = ParameterLayout(
        [
            ParameterBlock("dynamics", ("mass", "drag")),
            ParameterBlock("running_weights", ()),
            ParameterBlock("final_weights", ("w_p", "w_v")),
            ParameterBlock("goal", ("goal_px", "goal_py", "goal_vx", "goal_vy")),
        ]
    )

    def running_features(self, x, u, goal):
        return np.array([])

    def default_theta(self) -> np.ndarray:
        return np.delete(super().default_theta(), 2)


def test_an_empty_weight_block_is_a_zero_cost():
    model = MassWithoutRunningWeights()
    check_model(model, 0.1)
    theta = model.default_theta()
    assert model.running_cost(np.ones(4), np.ones(2), theta) == 0.0
    assert model.final_cost(np.zeros(4), theta) == pytest.approx(10.0 * 13.0)


def test_goal_helpers_check_sizes():
    model = PlanarPointMass()
    np.testing.assert_array_equal(model.goal_from_position([7.0, 8.0]), [7.0, 8.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"^position: expected 2 numbers"):
        model.goal_from_position([7.0])
    with pytest.raises(ValueError, match=r"^goal: expected 4 numbers"):
        model.theta_with_goal(model.default_theta(), [5.0])
    with pytest.raises(ValueError, match=r"^theta: expected 9 numbers"):
        model.theta_with_goal(model.default_theta()[:5], np.zeros(4))


def test_register_model_checks_its_arguments(monkeypatch):
    from oip_drake import models

    monkeypatch.setattr(models, "_REGISTRY", dict(models._REGISTRY))  # the registrations below stay here
    with pytest.raises(TypeError, match="factory"):
        register_model("not-callable", 5)
    with pytest.raises(ValueError, match="name"):
        register_model("", PlanarPointMass)
    register_model("returns-text", lambda: "hello")
    with pytest.raises(TypeError, match=r"model 'returns-text': its factory returned str"):
        get_model("returns-text")


def test_a_model_that_is_not_a_control_model_is_a_type_error():
    with pytest.raises(TypeError, match="model"):
        check_model("point-mass")
    assert isinstance(PlanarPointMass(), ControlModel)


def test_xy_needs_two_position_entries():
    from pydrake.examples import PendulumPlant

    from oip_drake.measurement import measurement_indices
    from oip_drake.models import from_drake_system

    pendulum = from_drake_system(
        PendulumPlant(), name="pendulum", goal_state_indices=(0,), final_blocks={"w": ((0,), 10.0)}
    )
    assert measurement_indices(pendulum, "position") == (0,)
    with pytest.raises(
        ValueError, match=r"^measurement: 'xy' needs 2 position entries, and model 'pendulum' has 1"
    ):
        measurement_indices(pendulum, "xy")
