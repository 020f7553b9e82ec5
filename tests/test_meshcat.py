"""Meshcat recordings of a run (these tests start Meshcat on localhost; the core tests never do)."""

import base64
import json
import re
import subprocess
import sys

import numpy as np
import pytest

from oip_drake.cli import main
from oip_drake.recordings import write_recording
from oip_drake.scenarios import reference_scenario

pytestmark = pytest.mark.meshcat


@pytest.fixture(scope="module")
def meshcat():
    from oip_drake.meshcat_recording import start_meshcat

    try:
        viewer = start_meshcat()
    except (RuntimeError, OSError) as error:  # Drake's "failed to open a websocket port", no network
        pytest.skip(f"Meshcat cannot start: {error}")
    assert "localhost" in viewer.web_url()
    return viewer


def commands(path) -> bytes:
    """The Meshcat commands embedded in a StaticHtml file, decoded."""
    html = path.read_text()
    blobs = re.findall(r'data:application/octet-binary;base64,([A-Za-z0-9+/=]+)"', html)
    return b"".join(base64.b64decode(blob) for blob in blobs)


def test_simulate_writes_a_self_contained_recording(tmp_path, meshcat, capsys):
    scenario = reference_scenario("r2").with_overrides(
        name="short", horizon=12, goal_schedule=[(0, (2.0, 10.0, 1.0)), (6, (10.0, 5.0, 1.0))]
    )
    scenario_path = tmp_path / "short.json"
    scenario_path.write_text(scenario.to_json())
    html = tmp_path / "run.html"
    assert main(["simulate", str(scenario_path), "--out", str(tmp_path / "out"), "--no-plots",
                 "--meshcat-html", str(html)]) == 0  # fmt: skip
    text = html.read_text()
    assert "<script src" not in text and "three" in text.lower()  # the viewer is inlined
    data = commands(html)
    assert b"set_animation" in data
    for path in (b"/run/agent", b"/run/goal_ellipsoid", b"/run/true_goal", b"/run/true_path"):
        assert path in data, path
    # One prediction and one observation per step.
    assert all(f"/run/predicted/{k:04d}".encode() in data for k in range(1, 12))
    assert all(f"/run/observations/{k:04d}".encode() in data for k in range(12))
    # results.json keeps only the usual snapshot steps.
    results = json.loads((tmp_path / "out" / "results.json").read_text())
    assert sorted(results["predicted_trajectories"]) == ["11", "5"]


def test_replay_writes_a_recording(tmp_path, meshcat):
    times = np.arange(0.0, 3.0, 0.02)
    positions = np.column_stack([0.5 * times, 0.2 * times, np.zeros_like(times)])
    csv = write_recording(tmp_path / "walk.csv", times, positions, np.zeros_like(positions))
    html = tmp_path / "walk.html"
    code = main(["replay", str(csv), "--model", "ground-robot", "--out", str(tmp_path / "out"), "--no-plots",
                 "--meshcat-html", str(html)])  # fmt: skip
    assert code == 0
    data = commands(html)
    assert b"set_animation" in data and b"/run/predicted/0010" in data


def test_the_core_does_not_load_meshcat():
    code = (
        "import sys, oip_drake.cli, oip_drake.diagrams, oip_drake.experiments, oip_drake.replay; "
        "from oip_drake.cli import _parser; _parser(); print('oip_drake.meshcat_recording' in sys.modules)"
    )
    output = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert output.stdout.strip() == "False"
