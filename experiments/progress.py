"""A small progress bar on stderr.

Drawn in place when stderr is a terminal (or when forced); forced onto a stream that is not
a terminal (a log file) it writes one line every ``line_every_s`` seconds instead. With a
``delay_s`` nothing appears before that many seconds have passed, so quick jobs stay quiet.
"""

from __future__ import annotations

import math
import sys
import time

__all__ = ["Progress"]


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = max(s, 0.0)
    return f"{s:.1f}s" if s < 60 else f"{int(s // 60)}m{int(s % 60):02d}s"


class Progress:
    """``with Progress(total, "generate") as bar: bar.update(k, note="acc 0.93")``.

    Shows done/total, elapsed time, the rate (items per second) and the ETA.
    """

    def __init__(
        self,
        total: int,
        label: str,
        enabled: bool | None = None,
        stream=None,
        delay_s: float = 0.0,
        line_every_s: float = 10.0,
    ) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream or sys.stderr
        isatty = getattr(self.stream, "isatty", lambda: False)()
        self.enabled = isatty if enabled is None else enabled
        self.inplace = isatty
        self.delay_s = delay_s
        self.line_every_s = line_every_s
        self.start = time.perf_counter()
        self._last = -math.inf
        self._drawn = False
        self._done = 0
        self._drawn_done = -1

    def line(self, done: int, note: str = "") -> str:
        """The text of the bar after ``done`` items."""
        elapsed = time.perf_counter() - self.start
        frac = min(done / self.total, 1.0)
        width = 30
        bar = "#" * int(frac * width) + "-" * (width - int(frac * width))
        rate = done / elapsed if elapsed > 0 else float("nan")
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        return (
            f"{self.label} [{bar}] {done}/{self.total} {_duration(elapsed)} {rate:.3g}/s eta {_duration(eta)}"
            f"{' ' + note if note else ''}"
        )

    def update(self, done: int, note: str = "", force: bool = False) -> None:
        self._done = done
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self.start < self.delay_s and not (force and self._drawn):
            return
        every = 0.1 if self.inplace else self.line_every_s
        if not force and now - self._last < every and not (done >= self.total and self._drawn):
            return
        self._last = now
        text = self.line(done, note)
        self.stream.write(f"\r{text}   " if self.inplace else f"{text}\n")
        self.stream.flush()
        self._drawn, self._drawn_done = True, done

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        if self.enabled and self._drawn:
            if self.inplace:
                self.stream.write("\n")
            elif self._drawn_done != self._done:
                self.stream.write(self.line(self._done) + "\n")
            self.stream.flush()
