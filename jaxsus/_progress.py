"""A dependency-free progress bar for long runs (stderr; never stdout, which holds results)."""

from __future__ import annotations

import sys
import time


def _fmt_s(s: float) -> str:
    if s < 60:
        return f"{s:.0f} s"
    if s < 3600:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    """`Progress(total, label, unit)`; `update(n_done)` as work completes, `close()` at the end.

    On a terminal the bar redraws in place; elsewhere (logs, CI) it prints a
    line at most every `every_s` seconds and at the end. `enabled=False`
    prints nothing. `rate_scale` converts units/s to the reported rate (e.g.
    road-steps per road, shown as M road-steps/s).
    """

    def __init__(self, total: int, label: str, unit: str = "", *, enabled: bool = True,
                 stream=None, every_s: float = 10.0, rate_scale: float | None = None,
                 rate_unit: str = "", start: int = 0):
        self.total, self.label, self.unit = int(total), label, unit
        self.enabled = bool(enabled) and self.total > 0
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every_s = every_s
        self.rate_scale, self.rate_unit = rate_scale, rate_unit
        self.start_done = int(start)  # already done (resumed): not in this run's rate
        self.done = int(start)
        self.t0 = time.perf_counter()
        self._last = -float("inf")
        self._width = 0
        self.note = ""  # e.g. the current loss; shown after the bar

    def _line(self) -> str:
        frac = self.done / self.total
        width = 24
        fill = round(frac * width)
        bar = "#" * fill + "." * (width - fill)
        el = time.perf_counter() - self.t0
        new = self.done - self.start_done
        parts = [f"{self.label} [{bar}] {self.done}/{self.total} {self.unit}".rstrip()]
        if new > 0 and el > 0:
            rate = new / el
            if self.rate_scale is not None:
                parts.append(f"{rate * self.rate_scale / 1e6:.2f} M {self.rate_unit}/s")
            left = (self.total - self.done) / rate
            parts.append(f"{_fmt_s(el)} elapsed" + (f", ~{_fmt_s(left)} left"
                                                    if self.done < self.total else ""))
        if self.note:
            parts.append(self.note)
        return ", ".join(parts)

    def update(self, done: int, note: str | None = None) -> None:
        self.done = min(int(done), self.total)
        if note is not None:
            self.note = note
        if not self.enabled:
            return
        now = time.perf_counter()
        final = self.done >= self.total
        if self.tty:
            line = self._line()
            pad = max(0, self._width - len(line))  # a shorter line must erase the last one
            self._width = len(line)
            print("\r" + line + " " * pad, end="\n" if final else "", file=self.stream, flush=True)
        elif final or now - self._last >= self.every_s:
            print(self._line(), file=self.stream, flush=True)
            self._last = now

    def close(self) -> None:
        if self.enabled and self.tty and self.done < self.total:
            print(file=self.stream, flush=True)  # leave the partial bar on its own line
