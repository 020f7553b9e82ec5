"""Replay a motion-capture recording (CSV) through the estimator and read the goal it finds.

    python examples/replay_csv.py                 # makes a recording first: out/replay-example/flight.csv
    python examples/replay_csv.py my_flight.csv   # your own 7-column log (time, x, y, z, roll, pitch, yaw)

Without an argument the script writes a 10 s flight of the hardware-experiment quadrotor to the
goal (2.5, 1.5, 0.6), sampled at 100 Hz with 5 mm / 5 mrad noise, so that it runs as it is.
The estimator measures x and y only (as in the paper's hardware experiment). The last line
printed is the distance (m) of the final goal estimate from the true goal, or from the last
recorded position when the true goal is not known.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from oip_drake.agent import simulate_agent
from oip_drake.models import get_model
from oip_drake.recordings import euler_from_quaternion, read_recording, write_recording
from oip_drake.replay import ReplaySettings, replay

MODEL = "quadrotor-hardware"
TRUE_GOAL = (2.5, 1.5, 0.6)
OUT = Path("out/replay-example")


def make_flight(path: Path, rate: float = 100.0, noise: float = 0.005, seed: int = 0) -> Path:
    """Writes the model's optimal flight to TRUE_GOAL (dt 0.1 s, 100 steps) as a noisy CSV log."""
    model = get_model(MODEL)
    states, _ = simulate_agent(model, 0.1, 100, model.default_theta(), [(0, TRUE_GOAL)])
    step_times = 0.1 * np.arange(states.shape[0])
    times = np.arange(0.0, step_times[-1] + 1e-9, 1.0 / rate)
    angles = np.unwrap(euler_from_quaternion(states[:, 6:10]), axis=0)
    rng = np.random.default_rng(seed)

    def sampled(columns: np.ndarray) -> np.ndarray:
        values = np.column_stack([np.interp(times, step_times, column) for column in columns.T])
        return values + noise * rng.normal(size=values.shape)

    path.parent.mkdir(parents=True, exist_ok=True)
    return write_recording(path, times, sampled(states[:, 0:3]), sampled(angles))


def main(argv: list[str]) -> float:
    """Replays the CSV named in ``argv`` (or a generated one); returns the final goal distance (m)."""
    path = Path(argv[0]) if argv else make_flight(OUT / "flight.csv")
    recording = read_recording(path)  # checks the columns, the time stamps and the values
    print(f"{path}: {recording.timing(0.1).summary()}")  # sample rate, jitter, gaps
    settings = ReplaySettings(measurement="xy", true_goal=None if argv else TRUE_GOAL)
    results = replay(recording, MODEL, settings)  # the replay diagram, run by Drake's Simulator
    written = results.write(OUT if not argv else Path("out") / f"replay-{path.stem}")
    final = results.to_json_dict()["final"]
    print(f"wrote {', '.join(str(item) for item in written)}")
    print(f"final goal estimate {np.round(final['goal_position_estimate'], 3)}")
    if final["goal_distance"] is not None:
        distance = final["goal_distance"]
        print(f"final distance to the true goal {distance:.4g} m")
    else:
        distance = final["distance_to_last_position"]
        print(f"final distance to the last recorded position {distance:.4g} m")
    return distance


if __name__ == "__main__":
    main(sys.argv[1:])
