"""The canonical diagrams as files: DOT (always), SVG (where Graphviz's ``dot`` exists), structure JSON.

``oip-drake diagram --out diagrams/`` regenerates them. Drake's DOT text names systems by
process-wide ids and lists edges in memory order; :func:`deterministic_dot` renumbers the ids in
order of appearance and sorts the edges, so the same diagram always gives the same file. The
structure file (systems, their ports, the connections) is what the tests compare with the builders.
"""

from __future__ import annotations

import json
import re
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


_EDGE = re.compile(r"^s\d+:y\d+:e -> s\d+:u\d+:w$")


def _natural_key(line: str) -> list:
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", line)]


def deterministic_dot(text: str) -> str:
    """``text`` (a ``GetGraphvizString`` of one diagram) with stable ids and sorted edges.

    Args:
        text: DOT text of a diagram drawn with ``max_depth=1``.

    Returns:
        The same graph with the diagram id replaced by 0, the systems numbered s1, s2, ... in the
        order they are declared, and every run of consecutive edge lines in natural sort order.
    """
    diagram_id = re.match(r"digraph _(\d+) \{", text)
    if diagram_id:
        number = diagram_id.group(1)
        text = re.sub(rf"\b_{number}\b", "_0", text)
        text = re.sub(rf"\bcluster{number}(diagram|subsystems)\b", r"cluster0\1", text)
    order: dict[str, str] = {}
    for match in re.finditer(r"^(s\d+) \[", text, flags=re.MULTILINE):
        order.setdefault(match.group(1), f"s{len(order) + 1}")
    text = re.sub(r"\b(s\d+)(?=[: \[])", lambda m: order.get(m.group(1), m.group(1)), text)
    lines, block, result = text.split("\n"), [], []
    for line in [*lines, None]:
        if line is not None and _EDGE.match(line):
            block.append(line)
            continue
        result += sorted(block, key=_natural_key)
        block = []
        if line is not None:
            result.append(line)
    return "\n".join(result)


def write_diagram_files(out_dir: Path) -> list[Path]:
    """Writes ``NAME.dot``, ``NAME.structure.json`` and, with Graphviz, ``NAME.svg`` per diagram.

    Args:
        out_dir: the folder to write into (created when missing).

    Returns:
        The paths written. Without Graphviz's ``dot`` program no SVG is written; the caller can
        tell with ``shutil.which("dot")`` (the CLI says so on stderr).
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    dot_program = shutil.which("dot")
    for name, diagram in canonical_diagrams().items():
        dot_path = out_dir / f"{name}.dot"
        dot_path.write_text(deterministic_dot(diagram.GetGraphvizString(max_depth=1)))
        structure_path = out_dir / f"{name}.structure.json"
        structure_path.write_text(json.dumps(diagram_structure(diagram), indent=2) + "\n")
        written += [dot_path, structure_path]
        if dot_program:
            svg_path = out_dir / f"{name}.svg"
            subprocess.run([dot_program, "-Tsvg", str(dot_path), "-o", str(svg_path)], check=True)
            written.append(svg_path)
    return written
