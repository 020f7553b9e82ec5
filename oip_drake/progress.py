"""A progress line on stderr for long runs: the studies' trials and a replay's steps.

One meter serves both, so that they report alike: the count, the rate, the elapsed time and
an ETA. On a terminal the line is rewritten in place; in a log file (CI, ``nohup``) a line is
printed at most every ``every`` seconds and at the end. A meter with a ``delay`` prints
nothing for a run that ends before it (a replay of a few seconds stays quiet).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO


class Progress:
    """Counts finished units of work and prints a progress line.

    Args:
        name: the line's prefix (the study's name, "replay").
        total: the units to finish.
        unit: what is counted, plural ("trials", "steps").
        resumed: units taken from an earlier run (reported beside the count, not in the rate).
        stream: where the line goes (default: stderr).
        every: the least seconds between two lines when the stream is not a terminal.
        delay: no line until this many seconds have passed since the meter was made.
        clock: the monotonic clock in seconds (tests pass their own).
    """

    def __init__(
        self,
        name: str,
        total: int,
        unit: str,
        resumed: int = 0,
        stream: TextIO | None = None,
        every: float = 10.0,
        delay: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.name, self.total, self.unit, self.resumed = name, total, unit, resumed
        self.stream = sys.stderr if stream is None else stream
        self.every, self.delay, self.clock = every, delay, clock
        self.start = clock()
        self.done = 0
        self.last = -math.inf  # when the last line was printed (not a terminal; -inf: none yet)
        self.open = False  # a terminal line without its newline yet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def line(self) -> str:
        """The progress line, as of now."""
        elapsed = self.clock() - self.start
        rate = self.done / elapsed if elapsed > 0 else 0.0
        remaining = self.total - self.done
        eta = 0.0 if remaining <= 0 else remaining / rate if rate > 0 else math.inf
        text = f"{self.name}: {self.done}/{self.total} {self.unit}"
        if self.resumed:
            text += f" (+{self.resumed} resumed)"
        return text + f", {rate:.2f} {self.unit}/s, elapsed {duration(elapsed)}, ETA {duration(eta)}"

    def update(self, done: int | None = None, total: int | None = None) -> None:
        """One more unit finished, or ``done`` of ``total`` (the signature of a ``progress``
        callback such as :func:`oip_drake.replay.replay`'s)."""
        self.done = self.done + 1 if done is None else done
        if total is not None:
            self.total = total
        now = self.clock()
        if now - self.start < self.delay:
            return
        finished = self.done >= self.total
        if self.tty:  # "\x1b[K" clears what a longer line before left at its end
            print("\r" + self.line() + "\x1b[K", end="\n" if finished else "", file=self.stream, flush=True)
            self.open = not finished
        elif now - self.last >= self.every or (finished and math.isfinite(self.last)):
            print(self.line(), file=self.stream, flush=True)
            self.last = now

    def finish(self) -> None:
        """Ends a terminal line left open (a run that stopped early or failed), or reports a run
        that had nothing to do (``total`` 0, no ``delay``); call it however the run ends."""
        if self.open:
            print(file=self.stream, flush=True)
            self.open = False
        elif self.total == 0 and not self.delay:
            print(self.line(), file=self.stream, flush=True)


def duration(seconds: float) -> str:
    """``seconds`` as 1h02m03s or 2m03s; "?" when not finite."""
    if not math.isfinite(seconds):
        return "?"
    seconds = round(seconds)
    hours, rest = divmod(seconds, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}h{minutes:02d}m{secs:02d}s" if hours else f"{minutes}m{secs:02d}s"
