"""Progress of long work on standard error, whatever standard error is.

On a terminal (or in a notebook) a tqdm bar; elsewhere (a pipe, a log file) a :class:`Heartbeat`:
one plain line every :func:`interval_s` seconds from a background thread, e.g.
``sweep: 640/100000 points, 12 s elapsed, ~30 min left`` or ``fit: fitting, 25 s elapsed`` —
it keeps reporting while the main thread waits in one long compiled call.
``$STANCE_PROGRESS_INTERVAL`` sets the interval in seconds (default 5).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time

INTERVAL_VARIABLE = "STANCE_PROGRESS_INTERVAL"
DEFAULT_INTERVAL_S = 5.0


def interval_s() -> float:
    """Seconds between two progress lines: ``$STANCE_PROGRESS_INTERVAL`` if a positive
    number, else 5."""
    try:
        value = float(os.environ.get(INTERVAL_VARIABLE, DEFAULT_INTERVAL_S))
    except ValueError:
        return DEFAULT_INTERVAL_S
    return value if math.isfinite(value) and value > 0 else DEFAULT_INTERVAL_S


def on_terminal(stream=None) -> bool:
    """Whether a tqdm bar can be drawn on ``stream`` (default stderr): a terminal or a notebook."""
    stream = sys.stderr if stream is None else stream
    return in_notebook() or bool(getattr(stream, "isatty", lambda: False)())


def in_notebook() -> bool:
    """Whether this process is a Jupyter kernel (an IPython shell started by ``IPKernelApp``).

    Not whether ``ipykernel`` is imported: ``jupyter_client`` imports it in the process that starts
    a kernel, e.g. one that runs a notebook with ``nbclient``."""
    ipython = sys.modules.get("IPython")
    shell = getattr(ipython, "get_ipython", lambda: None)()
    return shell is not None and "IPKernelApp" in getattr(shell, "config", {})


def duration_text(seconds: float) -> str:
    """``12 s``, ``3.5 min`` or ``1.2 h``."""
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 6000:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class Heartbeat:
    """Print ``label: status, N s elapsed`` (with ``done/total unit`` and the time left when a
    ``total`` is given) every ``interval`` seconds on ``stream`` until :meth:`close`.

    A context manager; the thread is a daemon and stops on any exit of the block, Ctrl-C included.
    """

    def __init__(
        self,
        label: str,
        status: str = "working",
        *,
        total: int | None = None,
        unit: str = "",
        initial: int = 0,
        stream=None,
        interval: float | None = None,
    ):
        self.label, self.status, self.total, self.unit = label, status, total, unit
        self.n = self._initial = initial
        self._stream = sys.stderr if stream is None else stream
        self._interval = interval_s() if interval is None else interval
        self._start = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name=f"{label} progress", daemon=True)
        self._thread.start()

    def update(self, count: int = 1) -> None:
        """``count`` more of ``total`` done (tqdm's ``update``)."""
        self.n += count

    def line(self) -> str:
        elapsed = time.monotonic() - self._start
        if self.total is None:
            return f"{self.label}: {self.status}, {duration_text(elapsed)} elapsed"
        text = f"{self.label}: {self.n}/{self.total} {self.unit}, {duration_text(elapsed)} elapsed"
        done_here = self.n - self._initial
        if done_here > 0 and self.n < self.total:
            text += f", ~{duration_text(elapsed / done_here * (self.total - self.n))} left"
        return text

    def _beat(self) -> None:
        while not self._stop.wait(self._interval):
            print(self.line(), file=self._stream, flush=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not threading.current_thread():
            self._thread.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()


class Silent:
    """No progress (``--quiet``): counts nothing, prints nothing; a context manager like the
    others."""

    def update(self, count: int = 1) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        pass


def progress_bar(total: int, label: str, unit: str, *, initial: int = 0, enabled: bool = True):
    """A tqdm bar on a terminal, a :class:`Heartbeat` elsewhere, nothing if not ``enabled``;
    each has ``update(count)`` and ``close()``."""
    if not enabled:
        return Silent()
    if on_terminal():
        from tqdm.auto import tqdm

        return tqdm(total=total, initial=initial, unit=unit, desc=label, file=sys.stderr)
    return Heartbeat(label, total=total, unit=unit, initial=initial)
