"""The progress meter of the studies and of replays, on a clock the test sets."""

import io

from oip_drake.progress import Progress, duration


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_log_lines_come_at_the_first_unit_then_at_most_every_period_and_at_the_end():
    clock, stream = Clock(), io.StringIO()
    meter = Progress("noise", 5, "trials", resumed=2, stream=stream, every=10.0, clock=clock)
    for seconds in (1.0, 5.0, 12.0, 13.0, 14.0):
        clock.now = 100.0 + seconds
        meter.update()
    lines = stream.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == [
        "noise: 1/5 trials (+2 resumed)",
        "noise: 3/5 trials (+2 resumed)",
        "noise: 5/5 trials (+2 resumed)",
    ]
    assert lines[-1] == "noise: 5/5 trials (+2 resumed), 0.36 trials/s, elapsed 0m14s, ETA 0m00s"
    meter.finish()
    assert len(stream.getvalue().splitlines()) == 3


def test_a_delayed_meter_is_silent_for_a_short_run_and_reports_a_long_one():
    clock, stream = Clock(), io.StringIO()
    short = Progress("replay", 0, "steps", stream=stream, delay=10.0, clock=clock)
    for step in range(1, 51):
        clock.now = 100.0 + 0.1 * step
        short.update(step, 50)
    assert stream.getvalue() == ""

    clock.now = 0.0
    long = Progress("replay", 0, "steps", stream=stream, delay=10.0, clock=clock)
    for step in range(1, 31):
        clock.now = float(step)  # one step a second: lines at 10 s and 20 s, and the end
        long.update(step, 30)
    lines = stream.getvalue().splitlines()
    assert [line.split(",")[0] for line in lines] == [
        "replay: 10/30 steps",
        "replay: 20/30 steps",
        "replay: 30/30 steps",
    ]
    assert lines[0].endswith("1.00 steps/s, elapsed 0m10s, ETA 0m20s")


def test_a_terminal_line_is_rewritten_in_place_and_ended_once():
    clock, stream = Clock(), Terminal()
    meter = Progress("noise", 3, "trials", stream=stream, clock=clock)
    for _ in range(3):
        clock.now += 1.0
        meter.update()
    meter.finish()
    text = stream.getvalue()
    assert (
        text.count("\r") == 3
        and text.count("\n") == 1
        and text.count("\x1b[K") == 3
        and text.endswith("3/3 trials, 1.00 trials/s, elapsed 0m03s, ETA 0m00s\x1b[K\n")
    )

    stopped = Terminal()
    meter = Progress("noise", 3, "trials", stream=stopped, clock=clock)
    clock.now += 1.0
    meter.update()
    assert not stopped.getvalue().endswith("\n")
    meter.finish()  # an interrupted study: the open line is ended
    assert stopped.getvalue().endswith("ETA 0m02s\x1b[K\n")
    silent = io.StringIO()
    failed = Progress("replay", 0, "steps", stream=silent, delay=10.0, clock=clock)
    failed.finish()  # a replay that failed before its first step prints nothing
    assert silent.getvalue() == ""


def test_a_run_with_nothing_to_do_still_reports_and_an_unknown_eta_is_a_question_mark():
    stream = io.StringIO()
    meter = Progress("noise", 0, "trials", resumed=4, stream=stream, clock=Clock())
    meter.finish()
    assert stream.getvalue() == "noise: 0/0 trials (+4 resumed), 0.00 trials/s, elapsed 0m00s, ETA 0m00s\n"
    waiting = Progress("noise", 2, "trials", stream=stream, clock=Clock())
    assert waiting.line().endswith("ETA ?")  # no unit finished yet: no rate
    assert duration(3725.4) == "1h02m05s" and duration(59.6) == "1m00s" and duration(float("inf")) == "?"
