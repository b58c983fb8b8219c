"""A one-line progress counter on stderr: count / total, rate and time left.

In-house rather than tqdm, which the default install does not have: the same line in every install.
`enabled=True` shows it only when stderr is a terminal (redrawn in place); "always" shows it anywhere
(on a file or pipe as a new line every 5 % of the work and at the end); False never.
"""
from __future__ import annotations

import sys
import time

PROGRESS_CHOICES = (True, False, "always")


def _fmt_time(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


class Progress:
    """count/total, rate and ETA on stderr; a no-op when disabled. Use as a context manager or close()."""

    def __init__(self, total: int, desc: str, *, enabled=True, initial: int = 0, unit: str = "it", stream=None):
        if enabled not in PROGRESS_CHOICES:
            raise ValueError(f"progress must be True (on a terminal), 'always' or False, got {enabled!r}.")
        self.stream = sys.stderr if stream is None else stream
        tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.active = enabled == "always" or (enabled is True and tty)
        self.tty = tty
        self.total, self.n, self.initial, self.desc, self.unit = int(total), int(initial), int(initial), desc, unit
        self._t0 = time.perf_counter()
        self._next = 0
        self._last_draw = 0.0
        self._closed = False

    def line(self) -> str:
        el = time.perf_counter() - self._t0
        done = self.n - self.initial
        rate = done / el if el > 0 and done > 0 else 0.0
        pct = f" ({100 * self.n / self.total:.0f} %)" if self.total else ""
        eta = _fmt_time((self.total - self.n) / rate) if rate > 0 and self.total else "?"
        return (f"{self.desc}: {self.n}/{self.total} {self.unit}{pct}, {rate:.2f} {self.unit}/s, "
                f"elapsed {_fmt_time(el)}, ETA {eta}")

    def update(self, k: int = 1):
        self.n += k
        if not self.active:
            return
        if self.tty:
            now = time.perf_counter()
            if now - self._last_draw >= 0.2 or self.n >= self.total:
                self._last_draw = now
                self.stream.write("\r" + self.line() + "\x1b[K")
                self.stream.flush()
        elif self.n >= self._next or self.n >= self.total:
            self.stream.write(self.line() + "\n")
            self.stream.flush()
            self._next = self.n + max(1, self.total // 20)

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self.active and self.tty:
            self.stream.write("\r" + self.line() + "\x1b[K\n")
            self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
