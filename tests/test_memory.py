"""A long run: consecutive scenarios in one process do not accumulate memory."""

from oip_drake.bench import memory_soak
from oip_drake.scenarios import Scenario, reference_scenario


def short_scenario(index: int) -> Scenario:
    data = reference_scenario("r2").to_dict()
    data.update(name=f"soak-{index}", horizon=20, goal_schedule=[{"step": 0, "goal": [2, 10, 1]}])
    data["noise"] = {"kind": "normal", "sigma": 0.01, "seed": index}
    return Scenario.from_dict(data)


def test_twenty_consecutive_scenarios_grow_memory_by_less_than_50_mb():
    sizes = memory_soak([short_scenario(i) for i in range(20)])
    growth = sizes[-1] - sizes[0]
    print(f"resident MB after each of 20 scenarios: {[round(s) for s in sizes]}; growth {growth:+.1f} MB")
    assert growth < 50, sizes


def test_released_diagram_frees_its_python_systems():
    import gc
    import weakref

    from oip_drake.diagrams import build_intention_prediction_diagram, run_to_end
    from oip_drake.systems.lifetime import release

    handles = build_intention_prediction_diagram(short_scenario(0))
    run_to_end(handles, 3)
    systems = [weakref.ref(s) for s in (handles.estimator, handles.agent, handles.noise, handles.plant)]
    release(handles.diagram)
    del handles
    gc.collect()
    assert all(reference() is None for reference in systems)


def test_release_reaches_systems_inside_nested_diagrams():
    import gc
    import weakref

    from pydrake.systems.framework import DiagramBuilder

    from oip_drake.diagrams import build_intention_prediction_diagram
    from oip_drake.systems.lifetime import release

    inner = build_intention_prediction_diagram(short_scenario(1))
    builder = DiagramBuilder()
    builder.AddSystem(inner.diagram)
    outer = builder.Build()
    systems = [weakref.ref(s) for s in (inner.estimator, inner.agent, inner.noise, inner.plant)]
    release(outer)
    del inner, outer, builder
    gc.collect()
    assert all(reference() is None for reference in systems)


def test_a_callback_of_a_freed_system_says_so():
    import pytest

    from oip_drake.systems.lifetime import weak_method

    class Owner:
        def method(self):
            return 1

    owner = Owner()
    callback = weak_method(owner.method)
    assert callback() == 1
    del owner
    with pytest.raises(RuntimeError, match="no longer exists"):
        callback()
