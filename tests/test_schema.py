"""docs/scenario.schema.json against the shipped scenario files and the loader."""

import copy
import json
from pathlib import Path

import jsonschema
import pytest
from hypothesis import HealthCheck, given, settings
from test_scenarios import BAD_INPUTS, DELETE, _set_path, _valid_dict, scenarios

from oip_drake.scenarios import REFERENCE_SCENARIOS, Scenario, ScenarioError, load_scenario

ROOT = Path(__file__).resolve().parents[1]
SCHEMA = json.loads((ROOT / "docs" / "scenario.schema.json").read_text())
VALIDATOR = jsonschema.Draft202012Validator(SCHEMA)
SHIPPED = sorted((ROOT / "examples" / "scenarios").glob("*.json"))

#: Rejections of the loader that a schema cannot express (sizes that depend on the model, the
#: order of the steps, the horizon, exclusive keys, the free memory). Every other bad input of the
#: scenario table must be rejected by the schema too.
SCHEMA_CANNOT_SEE = {
    ("model", "helicopter"),
    ("horizon", 100.0),  # JSON Schema counts 100.0 as an integer; the loader wants 100
    ("initial_state", "12 numbers"),
    ("true_theta", "23 numbers"),
    ("goal_schedule[0].step", 1),
    ("goal_schedule[1].step", 0),
    ("goal_schedule[2].step", 20),
    ("goal_schedule[2].step", 100),
    ("goal_schedule[1].goal", "2 numbers"),
    ("initial_guess.goal", "4 numbers"),
    ("initial_guess", "23 numbers"),
    ("filter", "23 numbers"),
    ("filter.R", "12 numbers"),
    ("filter.Q_start", "12 numbers"),
    ("horizon", 10**9),
}
#: ... and the loader's messages of rejections a schema cannot see among lists it can: a
#: physical parameter or weight of theta <= 0 (which entries those are depends on the model).
SCHEMA_CANNOT_SEE_MESSAGES = ("expected a number >= 0 (", "the model's dynamics are not finite")


def _key(path, value):
    """The case's entry in SCHEMA_CANNOT_SEE: lists (also inside an object) by their length and
    whether they hold only numbers."""
    if isinstance(value, dict):
        lists = [item for item in value.values() if isinstance(item, list)]
        value = lists[0] if lists else None
    if isinstance(value, list):
        numbers = all(isinstance(item, (int, float)) and not isinstance(item, bool) for item in value)
        if not numbers:
            return (path, f"{len(value)} entries")
        return (path, f"{len(value)} numbers")
    return (path, value)


def test_the_schema_is_a_valid_draft_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(SCHEMA)


@pytest.mark.parametrize("path", SHIPPED, ids=[path.name for path in SHIPPED])
def test_every_shipped_scenario_file_is_valid_and_loads(path):
    VALIDATOR.validate(json.loads(path.read_text()))
    assert load_scenario(path).horizon >= 2


def test_the_examples_ship_r2_r3_r4_and_a_noisy_scenario():
    assert {path.stem for path in SHIPPED} >= {"r2", "r3", "r4", "r2_noisy", "r2_noisy_positions"}
    for name in ("r2", "r3", "r4", "r2_noisy"):
        path = ROOT / "examples" / "scenarios" / f"{name}.json"
        assert load_scenario(path) == REFERENCE_SCENARIOS[name.replace("_", "-")]
    noisy = load_scenario(ROOT / "examples" / "scenarios" / "r2_noisy_positions.json")
    assert noisy.noise.sigma > 0 and noisy.measurement == "position"


def test_the_schema_accepts_every_adaptive_memory_setting():
    from oip_drake.adaptive_memory import AdaptiveMemory, memory_json

    tuned = AdaptiveMemory(
        false_alarm_rate=0.05, threshold=2.0, drift=0.5, baseline_rate=0.5, spread_rate=None, min_memory=3,
        max_memory=40,
        max_lookback=5, goal_variance=10.0, inflation_rule="fixed", full_inflation_level=3.0,
        inflated_entries="goal", update_in_new_window=False,
    )  # fmt: skip
    written = memory_json(tuned)
    assert set(written["adaptive"]) == set(AdaptiveMemory.__dataclass_fields__)
    data = REFERENCE_SCENARIOS["r4"].with_overrides(memory=tuned).to_dict()
    assert data["memory"] == written
    VALIDATOR.validate(data)


@pytest.mark.parametrize("name", sorted(REFERENCE_SCENARIOS))
def test_reference_scenarios_are_valid(name):
    VALIDATOR.validate(REFERENCE_SCENARIOS[name].to_dict())


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenarios())
def test_every_document_the_loader_writes_is_valid(scenario):
    VALIDATOR.validate(json.loads(scenario.to_json()))


@pytest.mark.parametrize(
    ("path", "value", "expected"), BAD_INPUTS, ids=[f"{p}={v!r}"[:40] for p, v, _ in BAD_INPUTS]
)
def test_the_schema_rejects_what_the_loader_rejects_where_a_schema_can(path, value, expected):
    data = _valid_dict()
    VALIDATOR.validate(copy.deepcopy(data))
    _set_path(data, path, value)
    with pytest.raises(ScenarioError):
        Scenario.from_dict(data)
    if not _is_strict_json(data):
        return  # NaN or Infinity: not JSON, though Python's parser reads them; the loader rejects them
    schema_rejects = not VALIDATOR.is_valid(data)
    invisible = _key(path, value) in SCHEMA_CANNOT_SEE or any(
        m in expected for m in SCHEMA_CANNOT_SEE_MESSAGES
    )
    if value is not DELETE and invisible:
        assert not schema_rejects, "the schema now sees this case: drop it from SCHEMA_CANNOT_SEE"
    else:
        assert schema_rejects, f"the schema accepts {path} = {value!r}, which the loader rejects"


def _is_strict_json(data) -> bool:
    try:
        json.dumps(data, allow_nan=False)
    except ValueError:
        return False
    return True


def test_noise_first_step_and_filter_r_start_and_q_start_are_valid_and_wrong_types_are_not():
    base = REFERENCE_SCENARIOS["r2"]
    scenario = base.with_overrides(
        noise={"kind": "normal", "sigma": 0.1, "seed": 1, "first_step": 1},
        filter={**base.filter.to_dict(), "R_start": [1e-4] * 13, "Q_start": [0.0] * 13},
    )
    document = scenario.to_dict()
    VALIDATOR.validate(document)
    assert document["noise"]["first_step"] == 1 and len(document["filter"]["R_start"]) == 13
    assert document["filter"]["Q_start"] == [0.0] * 13
    for path, bad in (
        ("noise", {"first_step": -1}),
        ("filter", {"R_start": 0.0}),
        ("filter", {"Q_start": -1e-3}),
        ("filter", {"Q_start": "small"}),
    ):
        broken = json.loads(json.dumps(document))
        broken[path].update(bad)
        assert not VALIDATOR.is_valid(broken), (path, bad)
