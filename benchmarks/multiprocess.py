"""Sweeps at scale, cases of benchmarks/run.py (docs/benchmarks.md, "Sweeps at scale").

* ``multiprocess``: one full-model sweep run by one process and by two local processes on
  ``jax.distributed`` (gloo collectives), interleaved; each process first sweeps a warm-up grid of
  the same chunk shape (tracing and compiling), then the timed sweep (its chunks, the all-gather,
  the Dataset).  ``multiprocess_sweep_speedup`` = one-process time / two-process time (process 0,
  medians); the wall times from start to exit (imports, ``jax.distributed.initialize``, warm-up)
  too. What bounds it: each process's CPU time over the timed sweep (all its threads; ``cores_busy``
  is the processes' CPU seconds over the sweep's seconds), and the same runs with each process held
  to a core of its own (``sched_setaffinity`` before jax loads, so XLA sizes its thread pool to it).
* ``bigsweep``: ``stance sweep --model quasistatic --out`` of 10^5 points (10^4 with ``--quick``),
  interrupted by SIGINT once its first chunk is checkpointed (SIGINT's default action restored in
  the child, which a background start may have told to ignore it) and resumed: time per point,
  progress lines, peak RSS of each run (``VmHWM``); and the peak RSS of chunked full-model sweeps
  at two chunk sizes and two grid sizes: memory per point of a chunk, and none per point of the
  grid.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]

SWEEP_SCRIPT = """
import json, os, sys, time
address, process_id, count, n, duration, chunk = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), \
int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6])
if sys.argv[7] == "one-core":   # process i on the i-th core it may use
    os.sched_setaffinity(0, \
{sorted(os.sched_getaffinity(0))[process_id % len(os.sched_getaffinity(0))]})
import jax
if count > 1:
    jax.distributed.initialize(coordinator_address=address, num_processes=count, \
process_id=process_id)
import numpy as np
from stance_jax import sweep as sw
from stance_jax.model import FullModel
options = dict(duration=duration, model=FullModel(), chunk_size=chunk, progress=False)
sw.sweep({"stiffness_scale": np.linspace(0.5, 0.6, chunk * count)}, **options)       \
# warm-up: trace, compile
t0, cpu0 = time.perf_counter(), time.process_time()
ds = sw.sweep({"stiffness_scale": np.linspace(0.6, 1.4, n)}, **options)
elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0
print(json.dumps({"sweep_s": elapsed, "cpu_s": cpu, "ok": int(ds.ok.sum()), \
"rms_sum": float(ds.rms_sway_rad.sum())}))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _sweep_processes(count: int, n: int, duration: float, chunk: int, cores: str = "all") -> dict:
    """``count`` processes sweep ``n`` points: process 0's result and times, every process's CPU
    seconds."""
    address = f"localhost:{_free_port()}"
    start = time.perf_counter()
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                SWEEP_SCRIPT,
                address,
                str(i),
                str(count),
                str(n),
                str(duration),
                str(chunk),
                cores,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
        )
        for i in range(count)
    ]
    outs = [p.communicate() for p in procs]
    wall = time.perf_counter() - start
    for p, (_, err) in zip(procs, outs):
        if p.returncode != 0:
            raise RuntimeError(f"{count}-process sweep failed: {err[-800:]}")
    results = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
    if len({(r["ok"], r["rms_sum"]) for r in results}) != 1:
        raise RuntimeError(f"processes returned different Datasets: {results}")
    return results[0] | {"wall_s": wall, "cpu_s": [r["cpu_s"] for r in results]}


def case_multiprocess(quick: bool) -> dict:
    n, duration, chunk = (256, 20.0, 16) if quick else (1024, 20.0, 32)
    configurations = {
        "1": (1, "all"),
        "2": (2, "all"),
        "1, one core": (1, "one-core"),
        "2, one core each": (2, "one-core"),
    }
    runs = {label: [] for label in configurations}
    for _ in range(1 if quick else 2):
        for label, (count, cores) in configurations.items():
            runs[label].append(_sweep_processes(count, n, duration, chunk, cores))
    if len({rs[0]["rms_sum"] for rs in runs.values()}) != 1:
        raise RuntimeError(
            f"the runs returned other numbers: { {k: rs[0]['rms_sum'] for k, rs in runs.items()} }"
        )
    med = {
        label: {
            "sweep_s": float(np.median([r["sweep_s"] for r in rs])),
            "wall_s": float(np.median([r["wall_s"] for r in rs])),
            "cores_busy": float(np.median([sum(r["cpu_s"]) / r["sweep_s"] for r in rs])),
        }
        for label, rs in runs.items()
    }
    by_field = {
        field: {label: m[field] for label, m in med.items()}
        for field in ("sweep_s", "wall_s", "cores_busy")
    }
    return dict(
        points=n,
        duration_s=duration,
        chunk=chunk,
        model="full (default settings: ExpRK4, rtol 1e-7)",
        how="jax.distributed on localhost, one CPU device per process, gloo all-gather",
        **by_field,
        points_per_s={label: n / m["sweep_s"] for label, m in med.items()},
        speedup=med["1"]["sweep_s"] / med["2"]["sweep_s"],
        wall_speedup=med["1"]["wall_s"] / med["2"]["wall_s"],
        one_core_slowdown=med["1, one core"]["sweep_s"] / med["1"]["sweep_s"],
        pinned_speedup=med["1, one core"]["sweep_s"] / med["2, one core each"]["sweep_s"],
        all=runs,
        identical=True,
    )


def _stance():
    exe = pathlib.Path(sys.executable).with_name("stance")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "stance_jax"]


def _high_water_mb(pid: int) -> float:
    """``VmHWM`` of ``pid`` (MB; 0 once it has exited).  Not ``wait4``'s ``ru_maxrss``: a child
    forked from this process starts with this process's peak, so every child reported the
    benchmark's own 3.4 GB."""
    try:
        with open(f"/proc/{pid}/status") as status:
            return next(int(line.split()[1]) / 1024 for line in status if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return 0.0


DEFAULT_SIGINT = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); "
    "os.execvp(sys.argv[1], sys.argv[1:])"
)
"""Run as ``python -c DEFAULT_SIGINT CMD...``: SIGINT's default action, then ``exec`` of ``CMD``.
A process started in the background by a non-interactive shell (``cmd &``, ``nohup cmd &``)
ignores SIGINT, its children inherit that, and Python then never raises KeyboardInterrupt: the
sweep to be interrupted ran to its end.  Not a ``preexec_fn``: that forks this multithreaded JAX
process (JAX's RuntimeWarning, and a child that can deadlock before its ``exec``)."""


def _run(cmd, env, stop_when=None) -> dict:
    """Run ``cmd``; SIGINT it once ``stop_when()`` holds.  Wall time, exit status, when the SIGINT
    went (s, or None), peak RSS (``VmHWM`` read every 0.1 s, so a peak in the last 0.1 s before exit
    can be missed), stderr."""
    start = time.perf_counter()
    peak = 0.0
    with tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(
            [sys.executable, "-c", DEFAULT_SIGINT, *cmd],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err,
            text=True,
            cwd=ROOT,
        )
        interrupted_at = None
        while proc.poll() is None:
            peak = max(peak, _high_water_mb(proc.pid))
            if stop_when is not None and interrupted_at is None and stop_when():
                proc.send_signal(signal.SIGINT)
                interrupted_at = time.perf_counter() - start
            time.sleep(0.1)
        err.seek(0)
        lines = err.read().splitlines()
    return dict(
        wall_s=time.perf_counter() - start,
        returncode=proc.returncode,
        sigint_at_s=interrupted_at,
        peak_rss_mb=peak,
        progress_lines=sum(ln.startswith("sweep: ") for ln in lines),
        last_lines=lines[-2:],
    )


MEMORY_SCRIPT = """
import json, sys
import numpy as np
from stance_jax import sweep as sw
from stance_jax.model import FullModel
n, duration, chunk = int(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
ds = sw.sweep({"stiffness_scale": np.linspace(0.6, 1.4, n)}, duration=duration, \
model=FullModel(), chunk_size=chunk,
              progress=False)
print(json.dumps({"ok": int(ds.ok.sum())}))
"""


def _full_model_memory(quick: bool) -> dict:
    duration = 20.0 if quick else 100.0
    chunks, factors = ((8, 16), (2, 4)) if quick else ((16, 64), (2, 8))
    env = dict(os.environ)
    base = _run(
        [sys.executable, "-c", "import stance_jax.sweep, diffrax, jax; jax.numpy.zeros(1)"], env
    )
    rows = []
    for chunk in chunks:
        for factor in factors:
            r = _run(
                [
                    sys.executable,
                    "-c",
                    MEMORY_SCRIPT,
                    str(chunk * factor),
                    str(duration),
                    str(chunk),
                ],
                env,
            )
            if r["returncode"] != 0:
                raise RuntimeError(f"full-model memory sweep failed: {r['last_lines']}")
            rows.append(
                dict(
                    chunk=chunk,
                    points=chunk * factor,
                    peak_rss_mb=r["peak_rss_mb"],
                    wall_s=r["wall_s"],
                )
            )
    by = {(r["chunk"], r["points"]): r["peak_rss_mb"] for r in rows}
    (c1, c2), (f1, f2) = chunks, factors
    per_chunk_point = (
        np.mean([by[c2, c2 * f] for f in factors]) - np.mean([by[c1, c1 * f] for f in factors])
    ) / (c2 - c1)
    per_grid_point = np.mean([(by[c, c * f2] - by[c, c * f1]) / (c * (f2 - f1)) for c in chunks])
    return dict(
        duration_s=duration,
        model="full (default settings: ExpRK4, rtol 1e-7)",
        samples_per_point=int(duration * 100) + 1,
        import_peak_rss_mb=base["peak_rss_mb"],
        rows=rows,
        mb_per_point_of_chunk=float(per_chunk_point),
        mb_per_point_of_grid=float(per_grid_point),
    )


def case_bigsweep(quick: bool) -> dict:
    n, chunk = (10_000, 500) if quick else (100_000, 500)
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "big.nc"
        partial = out.with_name(out.name + ".partial")
        env = dict(os.environ, STANCE_PROGRESS_INTERVAL="2")
        cmd = _stance() + [
            "sweep",
            "--stiffness-scale",
            f"0.5:1.5:{n}",
            "--model",
            "quasistatic",
            "--chunk-size",
            str(chunk),
            "--out",
            str(out),
        ]
        # SIGINT once the first chunk is checkpointed, whatever the machine's speed: the other
        # n / chunk - 1 chunks (19 or more) are still to run.
        first = _run(cmd, env, stop_when=lambda: any(partial.glob("chunk_*.npz")))
        done_first = len(list(partial.glob("chunk_*.npz")))
        if first["returncode"] == 0 and out.exists():  # nothing to resume
            when = (
                "no checkpoint was seen"
                if first["sigint_at_s"] is None
                else f"SIGINT sent at {first['sigint_at_s']:.1f} s"
            )
            raise RuntimeError(
                f"the sweep to be interrupted ran to its end ({first['wall_s']:.0f} s; {when})"
            )
        second = _run(cmd, env)
        if first["returncode"] != 130 or second["returncode"] != 0 or not out.exists():
            raise RuntimeError(
                f"interrupted/resumed sweep: exit {first['returncode']}, {second['returncode']}: "
                f"{first['last_lines']} {second['last_lines']}"
            )
        import xarray as xr

        with xr.open_dataset(out, engine="h5netcdf") as ds:
            points, ok = int(ds.ok.size), int(ds.ok.sum())
            size_mb = out.stat().st_size / 2**20
    resumed_points = n - done_first * chunk
    return dict(
        points=n,
        chunk=chunk,
        duration_s=20.0,
        model="quasistatic (--model quasistatic, checked)",
        command=" ".join(["stance"] + cmd[len(_stance()) : -1] + ["big.nc"]),
        interrupted_after_chunks=done_first,
        resumed_points=resumed_points,
        ok_points=ok,
        file_points=points,
        file_mb=size_mb,
        first_run=first,
        resumed_run=second,
        time_per_point_ms=1e3 * second["wall_s"] / resumed_points,
        peak_rss_mb=max(first["peak_rss_mb"], second["peak_rss_mb"]),
        full_model_memory=_full_model_memory(quick),
    )
