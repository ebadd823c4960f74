"""A progress line for long runs of tasks."""

from __future__ import annotations

import sys
import time


class Progress:
    """A one-line progress bar on stderr with rate and ETA (a line per 10 % if not a TTY)."""

    def __init__(self, total: int, already: int, stream=None, enabled: bool = True):
        self.total, self.already, self.count = total, already, 0
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = enabled and hasattr(self.stream, "isatty") and self.stream.isatty()
        self.t0 = self._last = time.perf_counter()
        self._clock = time.perf_counter
        self._next_tenth = 1

    @property
    def rate(self) -> float:
        elapsed = self._clock() - self.t0
        return self.count / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        done = self.already + self.count
        left = self.total - done
        rate = self.rate
        eta = f"{left / rate:.0f} s" if rate > 0 else "?"
        width = 30
        fill = int(width * done / self.total) if self.total else width
        return (f"sweep [{'#' * fill}{'.' * (width - fill)}] {done}/{self.total} "
                f"{rate:.1f} tasks/s, ETA {eta}")

    def update(self) -> None:
        self.count += 1
        if not self.enabled:
            return
        now = self._clock()
        done = self.already + self.count
        if self.tty and (now - self._last > 0.2 or done == self.total):
            self.stream.write("\r" + self.line())
            self.stream.flush()
            self._last = now
        elif not self.tty and done * 10 >= self._next_tenth * self.total:
            self.stream.write(self.line() + "\n")
            while done * 10 >= self._next_tenth * self.total:
                self._next_tenth += 1

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
