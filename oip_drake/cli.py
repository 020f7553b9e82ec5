"""The ``oip-drake`` command: simulate scenarios, run the demo and the benchmark, draw diagrams."""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import signal
import sys
from importlib import metadata
from pathlib import Path

from oip_drake.bench_options import add_bench_arguments
from oip_drake.outputs import writable_file, writable_folder
from oip_drake.progress import Progress


def _memory(value: str):
    """--memory: an integer >= 1, 'none' (OCIL) or 'adaptive' (the default adaptive settings)."""
    expected = f"expected an integer >= 1, 'none' or 'adaptive', got {value!r}"  # argparse names the option
    if value.lower() in ("none", "null", "ocil"):
        return None
    if value.lower() == "adaptive":
        return "adaptive"
    try:
        memory = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(expected) from None
    if memory < 1:
        raise argparse.ArgumentTypeError(expected)
    return memory


def package_version() -> str:
    """The installed package's version (from its metadata), or "unknown" when not installed."""
    try:
        return metadata.version("oip-drake")
    except metadata.PackageNotFoundError:
        return "unknown"


def _command(commands, name: str, summary: str, description: str) -> argparse.ArgumentParser:
    """A subcommand with a one-line ``summary`` (in ``oip-drake -h``) and a ``description``."""
    return commands.add_parser(name, help=summary, description=description)


def _add_run_outputs(parser: argparse.ArgumentParser, run: str, memory_default: str) -> None:
    """The options that ``simulate`` and ``replay`` share: --memory (its default described by
    ``memory_default``), --no-plots and --meshcat-html (recording the ``run``)."""
    parser.add_argument(
        "--memory", type=_memory, default=argparse.SUPPRESS,
        help=f"memory T_m in steps, 'none' for the full horizon or 'adaptive' (default: {memory_default})",
    )  # fmt: skip
    parser.add_argument("--no-plots", action="store_true", help="write results.json only (default: off)")
    parser.add_argument(
        "--meshcat-html", default=None, metavar="FILE",
        help=f"also record the {run} into a self-contained Meshcat HTML file (default: none)",
    )  # fmt: skip


class _Parser(argparse.ArgumentParser):
    """argparse's parser, whose "expected one argument" also says how to pass a value that starts
    with '-' (``--true-goal=-1,4``): argparse takes ``-1,4`` for an option and reports the value
    as missing."""

    def error(self, message: str):
        if message.endswith("expected one argument"):
            option = message.removeprefix("argument ").split(":")[0].split("/")[-1]
            message += f" (for a value that starts with '-', write {option}=VALUE)"
        super().error(message)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="oip-drake",
        description="Online intention prediction of optimal-control agents with Drake: estimate an "
        "agent's goal from observations of its state. Run 'oip-drake COMMAND -h' for a command's options.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    simulate = _command(
        commands, "simulate", "simulate a scenario file or built-in scenario (r2, r3, r4, r2-noisy)",
        "Run one scenario through the Drake simulation diagram (agent, plant, observation noise, "
        "estimator) and write results.json and two figures (goal error, top view).",
    )  # fmt: skip
    simulate.add_argument("scenario", help="path of a scenario JSON file, or r2 / r3 / r4 / r2-noisy")
    simulate.add_argument("--out", default=None, help="output folder (default: out/<scenario name>)")
    _add_run_outputs(simulate, "run", "the scenario's")
    simulate.add_argument(
        "--residual-convention", choices=("paper", "reference-code"), default=None,
        help="which prediction the observation is compared with (default: the scenario's)",
    )  # fmt: skip
    simulate.add_argument(
        "--start-state", choices=("estimated", "observed"), default=None,
        help="where each window's OCP starts (default: the scenario's start_state)",
    )  # fmt: skip
    simulate.add_argument(
        "--seed", type=int, default=None, help="noise seed (default: the scenario's noise.seed)"
    )

    demo = _command(
        commands, "demo", "run scenario R2 with noisy and with exact observations; write results and figures",
        "Simulate the reference scenario R2 (two goal switches) observed with normal noise 0.05 on every "
        "entry (r2-noisy, into OUT/noisy/) and observed exactly (into OUT/); each writes results.json, "
        "goal_error.png and top_view.png.",
    )  # fmt: skip
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")

    bench = _command(
        commands, "bench", "time the estimator and the OCP solvers (single-threaded)",
        "Time the estimator's updates on R2 and R4, cold OCP solves and the Newton-vs-SNOPT solve; "
        "optionally run scenarios in a row and report the process's memory.",
    )  # fmt: skip
    add_bench_arguments(bench)

    _add_replay_parser(commands)
    _add_experiment_parser(commands)

    diagram = _command(
        commands, "diagram", "write the DOT (and SVG) of each canonical diagram",
        "Write NAME.dot, NAME.structure.json and, where Graphviz's dot program is installed, NAME.svg "
        "for the simulation and the replay diagrams. The DOT text is deterministic.",
    )  # fmt: skip
    diagram.add_argument("--out", default="diagrams", help="output folder (default: diagrams/)")
    return parser


def _simulate(
    scenario_name: str,
    out: str | None,
    plots: bool,
    overrides: dict,
    seed: int | None,
    meshcat_html: str | None = None,
) -> Path:
    from oip_drake.adaptive_memory import AdaptiveMemory, memory_json
    from oip_drake.diagrams import simulate
    from oip_drake.estimator import estimates_start_state
    from oip_drake.scenarios import load_scenario

    scenario = load_scenario(scenario_name)
    if overrides:
        scenario = scenario.with_overrides(**overrides)
    estimated = estimates_start_state(scenario.start_state, scenario.residual_convention)
    if overrides.get("start_state") == "estimated" and not estimated:
        raise ValueError(
            "--start-state estimated: the reference-code convention starts every OCP at the observed "
            "state; give --residual-convention paper to estimate it"
        )
    start_state = "estimated" if estimated else "observed"
    if seed is not None and scenario.noise.sigma == 0:
        print(f"note: --seed {seed} changes nothing: scenario {scenario.name!r} has no observation noise",
              file=sys.stderr)  # fmt: skip
    out_dir = writable_folder(Path(out) if out else Path("out") / scenario.name, "--out")
    if meshcat_html:
        writable_file(meshcat_html, "--meshcat-html")
    memory = memory_json(scenario.memory)
    print(f"simulating {scenario.name!r}: T = {scenario.horizon}, "
          f"memory = {'none (full horizon)' if memory is None else memory}, "
          f"convention = {scenario.residual_convention}, start state = {start_state}",
          file=sys.stderr)  # fmt: skip
    kept = _snapshot_steps(scenario)
    every = tuple(range(scenario.horizon)) if meshcat_html else kept
    results = simulate(scenario, seed=seed, snapshot_steps=every)
    written = []
    if meshcat_html:
        written.append(_write_meshcat(results, meshcat_html, simulated=True))
        results.predicted_trajectories = {k: results.predicted_trajectories[k] for k in kept}
    written.insert(0, results.write_json(out_dir / "results.json"))
    from oip_drake.plotting import SIMULATION_FIGURES, remove_stale_figures, save_figures

    if plots:
        written += save_figures(results.to_json_dict(), out_dir)
    else:
        remove_stale_figures(out_dir, SIMULATION_FIGURES)
    final = results.goal_error[-1]
    seconds = results.update_seconds[1:]
    skipped = sum(status.startswith("skipped") for status in results.status)
    print(f"final goal error {final:.4g} (all {results.goal_estimate.shape[1]} goal entries), "
          f"{results.goal_position_error[-1]:.4g} (its position entries); median update "
          f"{1e3 * float(_median(seconds)):.1f} ms; {skipped} of {len(results.status) - 1} updates skipped",
          file=sys.stderr)  # fmt: skip
    if isinstance(scenario.memory, AdaptiveMemory):
        steps = ", ".join(str(detection["step"]) for detection in results.detections) or "none"
        print(f"goal switches detected at k = {steps}", file=sys.stderr)
    for item in written:
        print(item)
    return out_dir


def _write_meshcat(results, path: str, simulated: bool) -> Path:
    """Records ``results`` into the Meshcat HTML file ``path`` (Meshcat runs on localhost)."""
    from oip_drake.meshcat_recording import frames_from_replay, frames_from_simulation, write_meshcat_html

    frames = frames_from_simulation(results) if simulated else frames_from_replay(results)
    written = write_meshcat_html(frames, path)
    print(f"meshcat recording: {written} ({written.stat().st_size / 1e6:.2f} MB)", file=sys.stderr)
    return written


def _median(values):
    import numpy as np

    return np.median(values) if len(values) else float("nan")


def _snapshot_steps(scenario) -> tuple[int, ...]:
    """Steps at which the predicted trajectory is kept for the top view: before each switch, the end."""
    model = scenario.model_instance()
    switches = [step for step, _ in scenario.goal_schedule_full(model) if step > 0]
    return tuple(sorted({*(step - 1 for step in switches), scenario.horizon - 1}))


def _numbers(value: str) -> list[float]:
    try:
        return [float(item) for item in value.replace(",", " ").split()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {value!r}") from None


def _add_experiment_parser(commands) -> None:
    experiment = _command(
        commands, "experiment", "run a Monte-Carlo study of the paper (noise, two-switches, ..., timing)",
        "Run --trials random cases of every setting of a study in worker processes, writing each "
        "finished trial to OUT/trials/; then write summary.md, summary.json and the study's figures.",
    )  # fmt: skip
    experiment.add_argument(
        "name",
        help="noise | two-switches | three-switches | switch-interval | switch-tracking | memory | timing "
        "| adaptive",
    )
    experiment.add_argument(
        "--trials", type=int, default=None,
        help="random cases per setting (default: 100; with --summary-only, the stored study's)",
    )  # fmt: skip
    experiment.add_argument("--out", default=None, help="output folder (default: out/experiments/NAME)")
    experiment.add_argument(
        "--workers", type=int, default=None, help="worker processes (default: one per available core)"
    )
    experiment.add_argument(
        "--resume", action="store_true", help="keep finished trials, run the rest (default: off)"
    )
    experiment.add_argument("--seed", type=int, default=0, help="base seed of the trials (default: 0)")
    experiment.add_argument(
        "--summary-only", action="store_true",
        help="write the summary and figures from the trials stored in --out, running none (a study "
        "still running: its first complete trials, into OUT/partial/; default: off)",
    )  # fmt: skip
    experiment.add_argument("--quick", action="store_true", help=argparse.SUPPRESS)


@contextlib.contextmanager
def _termination_as_interrupt():
    """SIGTERM (``kill``) stops a study as Ctrl-C does: the runner then shuts its worker
    processes down and keeps the finished trials, where the default action would end this
    process at once and leave the workers running without it."""

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _experiment(arguments) -> Path:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from oip_drake.experiments import get_experiment, run_study
    from oip_drake.experiments.runner import SourceChangedError

    get_experiment(arguments.name)
    out_dir = Path(arguments.out) if arguments.out else Path("out") / "experiments" / arguments.name
    if arguments.summary_only:
        return _experiment_summary(arguments, out_dir)
    try:
        with _termination_as_interrupt():
            result = run_study(
                arguments.name, 100 if arguments.trials is None else arguments.trials, out_dir,
                workers=arguments.workers, resume=arguments.resume, base_seed=arguments.seed,
                quick=arguments.quick,
            )  # fmt: skip
    except KeyboardInterrupt:
        from oip_drake.experiments.runner import finished_trial_files

        trials = out_dir / "trials"
        stored = len(finished_trial_files(out_dir))
        where = f"{stored} finished trial{'s' * (stored != 1)} in {trials}" if stored else "no trial finished"
        print(f"\noip-drake experiment: interrupted; {where}; continue with --resume", file=sys.stderr)
        raise SystemExit(130) from None
    except SourceChangedError as error:
        raise ValueError(str(error)) from None
    except ValueError as error:
        raise _option_error(error, EXPERIMENT_OPTIONS) from error
    wall = f"wall time {result.wall_seconds:.0f} s"
    if result.earlier_seconds:
        wall = f"study wall time {result.wall_seconds:.0f} s (this run's and the earlier runs')"
    print(f"experiment {arguments.name}: {result.computed} trials computed, {result.resumed} resumed, {wall}",
          file=sys.stderr)  # fmt: skip
    for path in [out_dir / "summary.md", out_dir / "summary.json", *result.summary.figures]:
        print(path)
    return out_dir


def _experiment_summary(arguments, out_dir: Path) -> Path:
    """``experiment NAME --summary-only``: the summary of the trials stored in ``out_dir``."""
    from oip_drake.experiments.runner import summarize_study

    if arguments.resume or arguments.workers is not None:
        raise ValueError("--summary-only runs no trial: leave out --resume and --workers")
    if not (out_dir / "trials").is_dir():
        raise ValueError(f"--out: {out_dir} holds no trials/ folder to summarise")
    try:
        result = summarize_study(
            arguments.name, out_dir, arguments.trials, base_seed=arguments.seed, quick=arguments.quick
        )
    except ValueError as error:
        raise _option_error(error, EXPERIMENT_OPTIONS) from error
    count = len(next(iter(result.records.values())))
    print(f"experiment {arguments.name}: summary of {count} stored trial{'s' * (count != 1)} per setting, "
          f"study wall time {result.wall_seconds:.0f} s", file=sys.stderr)  # fmt: skip
    for path in [result.out_dir / "summary.md", result.out_dir / "summary.json", *result.summary.figures]:
        print(path)
    return result.out_dir


def _add_replay_parser(commands) -> None:
    replay = _command(
        commands, "replay", "replay a recorded motion-capture CSV through the estimator (headless)",
        "Read a recording, crop and resample it at the estimator's period, play it through the "
        "replay diagram and write results.json and three figures.",
    )  # fmt: skip
    replay.add_argument("csv", help="recording: time,x,y,z,roll,pitch,yaw per row (header optional)")
    replay.add_argument(
        "--model", required=True, help="registered model, e.g. quadrotor-hardware, ground-robot"
    )
    replay.add_argument(
        "--window",
        nargs=2,
        type=float,
        metavar=("T0", "T1"),
        default=None,
        help="crop to [T0, T1] s after the first sample (default: the whole recording)",
    )
    replay.add_argument("--dt", type=float, default=None, help="estimator period (default: the model's)")
    replay.add_argument("--measure", default="xy", help="full | position | xy | i,j,.. (default: xy)")
    replay.add_argument(
        "--true-goal", type=_numbers, default=None, help="known goal, e.g. 2,0,0.6 (default: none)"
    )
    replay.add_argument(
        "--initial-goal", type=_numbers, default=None, help="initial goal guess (default: the model's)"
    )
    replay.add_argument("--out", default=None, help="output folder (default: out/replay-<csv name>)")
    replay.add_argument(
        "--horizon", type=int, default=None,
        help="T in steps (default: the last resampled step of the window)",
    )  # fmt: skip
    # Default: oip_drake.replay.DEFAULT_MEMORY (not imported here: it would load pydrake to parse).
    _add_run_outputs(replay, "replay", "10")
    replay.add_argument(
        "--interpolation", choices=("nearest", "linear"), default="nearest",
        help="how samples are resampled at the period (default: nearest)",
    )  # fmt: skip
    replay.add_argument(
        "--velocities", action="store_true", help="finite-difference velocities and rates (default: off)"
    )
    replay.add_argument(
        "--columns",
        default=None,
        help="column map for other layouts, e.g. time=0,x=2,y=3,yaw=7 (header names work too; "
        "default: time,x,y,z,roll,pitch,yaw)",
    )
    replay.add_argument(
        "--P0",
        type=float,
        default=None,
        help="P0 on the entries other than the goal's position entries (default: 1e-7)",
    )
    replay.add_argument(
        "--P0-goal", type=float, default=None, help="P0 on the goal's position entries (default: 0.01)"
    )
    replay.add_argument("--R", type=float, default=None, help="measurement variance, R = R I (default: 1e-4)")
    replay.add_argument(
        "--Q-goal", type=float, default=None,
        help="random-walk variance of the goal's position entries per estimator step, which lets "
        "the estimate follow a goal switch; 0 suits a recording with one goal (default: 0)",
    )  # fmt: skip
    replay.add_argument(
        "--start-state", choices=("estimated", "observed"), default="estimated",
        help="where each window's OCP starts (default: estimated)",
    )  # fmt: skip
    replay.add_argument(
        "--start-hypothesis-steps", type=int, default=10, metavar="N",
        help="steps over which half-turned start attitudes run beside the observed one when the "
        "attitude is measured and very noisy (R >= 2/11.34 = 0.1764); 0: off (default: 10)",
    )  # fmt: skip


def _column_map(text: str | None) -> dict | None:
    if text is None:
        return None
    columns = {}
    for item in text.split(","):
        channel, _, column = item.partition("=")
        if not column:
            raise ValueError(f"--columns: expected channel=column items, got {item!r}")
        channel = channel.strip().lower()
        if channel in columns:
            raise ValueError(f"--columns: channel {channel!r} is given more than once")
        column = column.strip()
        if column[1:].isdigit() if column[:1] in "+-" else column.isdigit():
            if int(column) < 0:
                raise ValueError(f"--columns: {channel}: expected a column number >= 0, got {column}")
            columns[channel] = int(column)
        else:
            columns[channel] = column
    return columns


def _number(value) -> str:
    """A number of a results summary (None, a non-finite value in results.json, as n/a)."""
    return "n/a" if value is None else f"{value:.4g}"


#: The replay options by the names of the settings they set (an error names the option).
REPLAY_OPTIONS = {
    "P0_goal_position": "--P0-goal", "P0": "--P0", "R": "--R", "Q_goal_position": "--Q-goal",
    "true_goal": "--true-goal",
    "initial_goal": "--initial-goal", "horizon": "--horizon", "dt": "--dt", "window": "--window",
    "measurement": "--measure", "memory": "--memory", "start_hypothesis_steps": "--start-hypothesis-steps",
    "columns": "--columns", "model": "--model",
}  # fmt: skip
#: A replay that runs longer than this (s) prints a progress line (rewritten in place on a
#: terminal, else every 10 s and at the end).
REPLAY_PROGRESS_DELAY = 10.0
#: The study settings run_study names in its errors, by the option that sets them.
EXPERIMENT_OPTIONS = {"trials": "--trials", "workers": "--workers", "seed": "--seed"}


def _option_error(error: ValueError, options: dict[str, str]) -> ValueError:
    """``error`` with its leading setting name (``"P0_goal_position: ..."``) replaced by the
    command-line option that sets it (``"--P0-goal: ..."``)."""
    field, separator, rest = str(error).partition(": ")
    if separator and field in options:
        return ValueError(f"{options[field]}: {rest}")
    return error


def _replay(arguments) -> Path:
    try:
        return _replayed(arguments)
    except ValueError as error:
        raise _option_error(error, REPLAY_OPTIONS) from error


def _replayed(arguments) -> Path:
    from oip_drake import replay
    from oip_drake.recordings import read_recording

    out_dir = Path(arguments.out) if arguments.out else Path("out") / f"replay-{Path(arguments.csv).stem}"
    writable_folder(out_dir, "--out")
    if arguments.meshcat_html:
        writable_file(arguments.meshcat_html, "--meshcat-html")
    recording = read_recording(arguments.csv, _column_map(arguments.columns))
    filter_options = {
        "P0": arguments.P0, "P0_goal_position": arguments.P0_goal, "R": arguments.R,
        "Q_goal_position": arguments.Q_goal,
    }  # fmt: skip
    filter_values = {key: value for key, value in filter_options.items() if value is not None}
    settings = replay.ReplaySettings(
        dt=arguments.dt,
        window=None if arguments.window is None else tuple(arguments.window),
        measurement=arguments.measure,
        interpolation=arguments.interpolation,
        velocities=arguments.velocities,
        horizon=arguments.horizon,
        memory=getattr(arguments, "memory", replay.DEFAULT_MEMORY),
        initial_goal=arguments.initial_goal,
        true_goal=arguments.true_goal,
        start_state=arguments.start_state,
        start_hypothesis_steps=arguments.start_hypothesis_steps,
        **filter_values,
    )
    meter = Progress("replay", 0, "steps", delay=REPLAY_PROGRESS_DELAY)
    try:
        results = replay.replay(
            recording, arguments.model, settings, every_prediction=bool(arguments.meshcat_html),
            progress=meter.update,
        )  # fmt: skip
    finally:
        meter.finish()  # ends a terminal line before an error is printed
    # The timing of the recording (its --window), with the gap rule of the resampling (as in
    # results.json); the line below says when the horizon replays only part of it.
    print(f"replayed {arguments.csv}, recorded: {results.sampled.timing.summary()}", file=sys.stderr)
    if results.cut_by_horizon:
        # Of the steps a default replay runs: all but the last, the final time at the end of the data.
        dt, horizon, data = results.sampled.dt, results.horizon, results.recorded_steps - 1
        print(f"replayed {results.steps} of {data} steps: the horizon T = {horizon} ({horizon * dt:g} s) "
              f"ends before the data ({data * dt:g} s)", file=sys.stderr)  # fmt: skip
    recorded = []
    if arguments.meshcat_html:
        recorded.append(_write_meshcat(results, arguments.meshcat_html, simulated=False))
        kept = replay.snapshot_steps(results.steps)
        results.predicted_trajectories = {
            k: v for k, v in results.predicted_trajectories.items() if k in kept
        }
    written = [*results.write(out_dir, plots=not arguments.no_plots), *recorded]
    final = results.to_json_dict()["final"]
    skipped = sum(status.startswith("skipped") for status in results.status)
    estimate = ", ".join(_number(value) for value in final["goal_position_estimate"])
    summary = f"final goal estimate [{estimate}]"
    if final["goal_distance"] is not None:
        summary += f", {_number(final['goal_distance'])} m from the true goal"
    summary += (
        f", {_number(final['distance_to_last_position'])} m from the last recorded position; "
        f"{skipped} skipped"
    )
    print(summary, file=sys.stderr)
    for item in written:
        print(item)
    return out_dir


def _diagram(out: str) -> None:
    from oip_drake.diagram_files import write_diagram_files

    for path in write_diagram_files(Path(out)):
        print(path)
    if shutil.which("dot") is None:
        print("oip-drake diagram: Graphviz's 'dot' program was not found: wrote the DOT and structure "
              "files only, no SVG (install Graphviz, e.g. 'apt install graphviz', and run again)",
              file=sys.stderr)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    """Runs the ``oip-drake`` command with ``argv`` (default: ``sys.argv[1:]``); returns the exit status."""
    argv = sys.argv[1:] if argv is None else argv
    arguments = _parser().parse_args(argv)
    try:
        if arguments.command == "bench":
            os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
            from oip_drake import bench

            return bench.run(arguments)
        if arguments.command == "simulate":
            from oip_drake.validation import check_seed

            if arguments.seed is not None:
                check_seed(arguments.seed, "--seed")
            overrides = {}
            if hasattr(arguments, "memory"):
                overrides["memory"] = arguments.memory
            if arguments.residual_convention:
                overrides["residual_convention"] = arguments.residual_convention
            if arguments.start_state:
                overrides["start_state"] = arguments.start_state
            _simulate(
                arguments.scenario, arguments.out, not arguments.no_plots, overrides, arguments.seed,
                arguments.meshcat_html,
            )  # fmt: skip
        elif arguments.command == "demo":
            noisy_dir = _simulate("r2-noisy", str(Path(arguments.out) / "noisy"), True, {}, None)
            out_dir = _simulate("r2", arguments.out, True, {}, None)
            print(f"demo: results and figures of scenario R2 are in {out_dir.resolve()}/, "
                  f"with noisy observations in {noisy_dir.resolve()}/", file=sys.stderr)  # fmt: skip
        elif arguments.command == "diagram":
            _diagram(arguments.out)
        elif arguments.command == "replay":
            _replay(arguments)
        elif arguments.command == "experiment":
            _experiment(arguments)
    except (ValueError, OSError) as error:
        print(f"oip-drake {arguments.command}: error: {error}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
