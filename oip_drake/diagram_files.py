"""The canonical diagrams as files: DOT (always), SVG (where Graphviz's ``dot`` exists), structure JSON.

``oip-drake diagram --out diagrams/`` regenerates them. The structure file (systems, their ports,
the connections) is what the tests compare, since DOT text carries process-specific ids.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
from pydrake.systems.framework import Diagram

from oip_drake.diagrams import build_intention_prediction_diagram, build_replay_diagram
from oip_drake.scenarios import reference_scenario
from oip_drake.systems.estimator import IntentionEstimator


def canonical_diagrams() -> dict[str, Diagram]:
    """The simulation diagram of R2 and a replay diagram of a short recording."""
    scenario = reference_scenario("r2")
    simulation = build_intention_prediction_diagram(scenario).diagram
    model = scenario.model_instance()
    estimator = IntentionEstimator(
        model, dt=scenario.dt, horizon=scenario.horizon, memory=scenario.memory,
        initial_theta=scenario.initial_theta(model), filter_settings=scenario.filter_settings(model),
    )  # fmt: skip
    times = scenario.dt * np.arange(3)
    recording = np.tile(model.default_initial_state(), (3, 1))
    replay = build_replay_diagram(times, recording, estimator).diagram
    return {"simulation": simulation, "replay": replay}


def diagram_structure(diagram: Diagram) -> dict:
    """Systems (name, class, ports) and connections of ``diagram``, independent of object ids."""
    systems = {}
    for system in diagram.GetSystems():
        systems[system.get_name()] = {
            "class": type(system).__name__,
            "inputs": [system.get_input_port(i).get_name() for i in range(system.num_input_ports())],
            "outputs": [system.get_output_port(i).get_name() for i in range(system.num_output_ports())],
        }
    connections = sorted(
        f"{source.get_name()}.{source.get_output_port(int(output)).get_name()} -> "
        f"{destination.get_name()}.{destination.get_input_port(int(input_index)).get_name()}"
        for (destination, input_index), (source, output) in diagram.connection_map().items()
    )
    return {"name": diagram.get_name(), "systems": systems, "connections": connections}


def write_diagram_files(out_dir: Path) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    dot_program = shutil.which("dot")
    for name, diagram in canonical_diagrams().items():
        dot_path = out_dir / f"{name}.dot"
        dot_path.write_text(diagram.GetGraphvizString(max_depth=1))
        structure_path = out_dir / f"{name}.structure.json"
        structure_path.write_text(json.dumps(diagram_structure(diagram), indent=2) + "\n")
        written += [dot_path, structure_path]
        if dot_program:
            svg_path = out_dir / f"{name}.svg"
            subprocess.run([dot_program, "-Tsvg", str(dot_path), "-o", str(svg_path)], check=True)
            written.append(svg_path)
    return written
