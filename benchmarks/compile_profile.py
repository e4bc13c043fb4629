"""Where the test suite's time goes: JAX's tracing, lowering and compiling per test (pytest plugin).

    PYTHONPATH=benchmarks python -m pytest -n 2 --dist loadfile -p compile_profile
    python benchmarks/compile_profile.py [FOLDER]     # the totals and the 40 costliest tests

Every process of the run (each xdist worker) adds the durations JAX reports through
``jax.monitoring`` (``/jax/core/compile/*``: tracing, lowering to MLIR, XLA's backend compile; and
the persistent cache's retrievals) to the test that was running, and writes them with each test's
wall time to ``FOLDER/<worker>.json`` (``$COMPILE_PROFILE_DIR``, default
``benchmarks/compile_profile``) when it ends.  Programs compiled inside subprocesses (the ``stance``
commands and notebook kernels the tests start) are not seen.  Used for docs/benchmarks.md, "The test
suite's time".
"""

from __future__ import annotations

import collections
import json
import os
import pathlib
import sys
import time

DEFAULT_FOLDER = pathlib.Path(__file__).resolve().parent / "compile_profile"
COMPILE_EVENTS = (
    "/jax/core/compile/jaxpr_trace_duration",
    "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "/jax/core/compile/backend_compile_duration",
)

_running = ["<collection>"]
_durations: dict[str, dict[str, float]] = collections.defaultdict(
    lambda: collections.defaultdict(float)
)
_started: dict[str, float] = {}
_wall_s: dict[str, float] = {}


def _record(event: str, duration: float, **_) -> None:
    _durations[_running[0]][event] += duration


def pytest_configure(config):
    import jax.monitoring

    jax.monitoring.register_event_duration_secs_listener(_record)


def pytest_runtest_protocol(item, nextitem):
    _running[0] = item.nodeid
    _started[item.nodeid] = time.perf_counter()


def pytest_runtest_logfinish(nodeid, location):
    _wall_s[nodeid] = time.perf_counter() - _started[nodeid]


def pytest_sessionfinish(session):
    folder = pathlib.Path(os.environ.get("COMPILE_PROFILE_DIR", DEFAULT_FOLDER))
    folder.mkdir(parents=True, exist_ok=True)
    worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
    events = {test: dict(durations) for test, durations in _durations.items()}
    (folder / f"{worker}.json").write_text(json.dumps({"events": events, "wall_s": _wall_s}))


def summary(folder: pathlib.Path, top: int = 40) -> str:
    """The run's totals per event and its ``top`` tests by compile-related seconds."""
    totals, compile_s, wall_s = collections.Counter(), {}, {}
    files = sorted(folder.glob("*.json"))
    if not files:
        raise SystemExit(f"{folder}: no profile (*.json) there; run pytest with -p compile_profile")
    for path in files:
        run = json.loads(path.read_text())
        wall_s.update(run["wall_s"])
        for test, events in run["events"].items():
            totals.update(events)
            compile_s[test] = sum(events.get(name, 0.0) for name in COMPILE_EVENTS)
    test_s = sum(wall_s.values())
    lines = [f"{len(wall_s)} tests, {test_s:.0f} s of test time in {len(files)} process(es)"]
    lines += [f"{seconds:9.1f} s  {event}" for event, seconds in totals.most_common()]
    lines.append(f"\n{'compile s':>9} {'wall s':>7}  test")
    for test in sorted(compile_s, key=compile_s.get, reverse=True)[:top]:
        lines.append(f"{compile_s[test]:9.1f} {wall_s.get(test, 0.0):7.1f}  {test}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(summary(pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_FOLDER))
