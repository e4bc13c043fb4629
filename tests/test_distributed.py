"""Sweeps and batch fits across two real processes on ``jax.distributed``.

Two local CPU processes (``jax.distributed.initialize(coordinator_address="localhost:<port>",
num_processes=2, process_id=i)``, gloo collectives) run the same script; one plain process runs it
too.  Each process must evaluate only its share (chunks k with k mod 2 = i, every second
recording), and every process must return the one-process numbers, bit for bit: a sweep without
a path, a sweep with a path stopped after one chunk per process and resumed, and a batch fit of
recordings of unequal length.  Processes given different sweeps are refused.  ``stance sweep``
prints its result on process 0 only, and one process computes no cross-process digest.

The three processes need the machine to themselves, so the file runs only with
``STANCE_TEST_DISTRIBUTED=1``, which ``.ci/run`` sets for a second, serial pytest call after the
README's test command.  Twice one process missed jax.distributed's 300 s shutdown barrier; the one
cause found (18 December 2026, from the checkpoint folder left behind) was a race of the two
processes writing the sweep's manifest, where the loser raised and the other waited in the
all-gather (fixed in ``sweep.store.open_partial``; ``tests/test_sweep.py`` tests the race).
"""

import os
import pickle
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

pytestmark = [
    pytest.mark.slow,  # three processes, each compiling its sweeps and fits
    pytest.mark.skipif(
        os.environ.get("STANCE_TEST_DISTRIBUTED") != "1",
        reason="run alone with STANCE_TEST_DISTRIBUTED=1 (as .ci/run does)",
    ),
]

WORKER = textwrap.dedent("""
    import os, pickle, sys
    import jax
    address, process_id, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    if address != "none":
        jax.distributed.initialize(coordinator_address=address, num_processes=2, \
process_id=process_id)
    jax.config.update("jax_compilation_cache_dir", os.environ["STANCE_JAX_CACHE"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    import numpy as np
    import stance_jax
    import fit
    from fit import core
    from stance_jax import processes, sweep as sw
    from stance_jax.io.trace import Trace
    from stance_jax.model import FullModel
    from stance_jax.solver import SolverSettings
    from stance_jax.sweep import evaluate
    from stance_jax.verification.noise_driven import simulate_noise_driven

    chunks, batches, digests = [], [], []     # what this process evaluated, and digested
    run_chunk, optimise, digest = evaluate.run_chunk, core.optimise, processes.digest
    processes.digest = lambda *a: digests.append(len(a)) or digest(*a)
    evaluate.run_chunk = lambda plan, base, start, *a: chunks.append(start) \
or run_chunk(plan, base, start, *a)
    core.optimise = lambda objective, method, U0, **k: batches.append(len(U0)) \
or optimise(objective, method, U0, **k)

    # 6 points in chunks of 2: chunks 0 and 2 on process 0, chunk 1 on process 1; the stiffness-only
    # point runs out of steps (a failing point must stay in its place)
    axes = {"condition": ["damped-100", "stiffness-only"], "stiffness_scale": [0.7, 1.0, 1.3]}
    options = dict(duration=1.0, alpha0=0.01, model=FullModel(), chunk_size=2, progress=False,
                   settings=SolverSettings(max_steps=200))
    results = {"layout": processes.layout()}
    results["pathless"] = sw.sweep(axes, **options).to_dict()
    results["pathless_chunks"], chunks[:] = list(chunks), []
    path = os.path.join(out, "sweep.nc")
    results["stopped"] = sw.sweep(axes, **options, path=path, max_chunks=1)
    results["stopped_chunks"], chunks[:] = list(chunks), []
    results["resumed"] = sw.sweep(axes, **options, path=path).to_dict()
    results["resumed_chunks"] = list(chunks)
    results["saved"] = sw.load(path).to_dict() if address == "none" or process_id == 0 else None
    results["partial_left"] = os.path.exists(path + ".partial")
    if address != "none":
        try:
            sw.sweep(axes, **(options | {"seed": process_id}))
        except processes.ProcessMismatch as error:
            results["mismatch"] = str(error)

    p = stance_jax.thesis_parameters().scaled(1.0, 10.0)
    ys = jax.vmap(lambda k: simulate_noise_driven(p, 1.0, 2e-4, 0.05, 700, k))(\
jax.random.split(jax.random.PRNGKey(0), 3))
    traces = [Trace(np.arange(n) * 0.05, np.asarray(y[:n]), f"seed {s}") \
for s, (y, n) in enumerate(zip(ys, [500, 700, 600]))]
    fits = fit.fit_batch(traces, [fit.Scale("stiffness"), fit.Scale("damping")], "stochastic")
    results["fits"] = [(r.source, r.estimates, r.std_errors, r.log_likelihood, r.iterations) \
for r in fits]
    results["fit_batches"], results["digests"] = batches, len(digests)

    import contextlib, io
    from stance_jax.cli import main
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        status = main(["sweep", "--stiffness-scale", "0.8:1.2:3", "--duration", "1",
                       "--chunk-size", "1", "--model", "full", "--json", "--quiet"])
    results["cli"] = (status, stdout.getvalue(), stderr.getvalue())
    with open(os.path.join(out, f"results_{process_id if address != 'none' else 'one'}.pkl"), \
"wb") as f:
        pickle.dump(results, f)
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _equal(a, b, where=""):
    """Recursive exact equality of to_dict() trees (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _equal(a[k], b[k], f"{where}/{k}")
    elif isinstance(a, (list, tuple, np.ndarray)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), err_msg=where)
    elif isinstance(a, float) and np.isnan(a):
        assert isinstance(b, float) and np.isnan(b), where
    else:
        assert a == b, where


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    env = dict(
        os.environ,
        JAX_PLATFORMS="cpu",
        OPENBLAS_NUM_THREADS="1",
        STANCE_JAX_CACHE=os.environ.get(
            "STANCE_JAX_CACHE", os.path.expanduser("~/.cache/stance_jax")
        ),
    )
    one, two = tmp_path_factory.mktemp("one"), tmp_path_factory.mktemp("two")
    address = f"localhost:{_free_port()}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, address, str(i), str(two)],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in (0, 1)
    ]
    reference = subprocess.run(
        [sys.executable, "-c", WORKER, "none", "0", str(one)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    logs = [p.communicate(timeout=600)[0] for p in procs]
    assert reference.returncode == 0, reference.stderr[-3000:]
    for p, log in zip(procs, logs):
        assert p.returncode == 0, log[-3000:]
    load = lambda path: pickle.loads(path.read_bytes())  # noqa: E731
    return load(one / "results_one.pkl"), [load(two / f"results_{i}.pkl") for i in (0, 1)]


def test_each_process_evaluates_its_share(runs):
    one, (p0, p1) = runs
    assert one["layout"] == (0, 1) and p0["layout"] == (0, 2) and p1["layout"] == (1, 2)
    assert one["pathless_chunks"] == [0, 2, 4]
    assert (p0["pathless_chunks"], p1["pathless_chunks"]) == ([0, 4], [2])
    assert (p0["stopped_chunks"], p1["stopped_chunks"]) == ([0], [2])  # max_chunks=1 each
    assert (p0["resumed_chunks"], p1["resumed_chunks"]) == ([4], [])  # the rest, nothing twice
    assert one["fit_batches"] == [3] and p0["fit_batches"] == [2] and p1["fit_batches"] == [1]


def test_every_process_returns_the_one_process_numbers(runs):
    one, (p0, p1) = runs
    assert (
        one["stopped"] is None and p0["stopped"] is None and p1["stopped"] is None
    )  # a chunk was missing
    ok, steps = (one["pathless"]["data_vars"][k]["data"] for k in ("ok", "num_steps"))
    assert ok[1] == [False, False, False] and True in ok[0], (
        ok,
        steps,
    )  # stiffness-only ran out of steps
    for process in (p0, p1):
        for key in ("pathless", "resumed"):
            _equal(process[key], one[key], key)
        assert [f[0] for f in process["fits"]] == [
            "seed 0",
            "seed 1",
            "seed 2",
        ]  # the original order
        # a share of one recording is a vmapped batch of one, compiled apart: equal to rounding
        # (~3e-14)
        numbers = lambda fits: [list(f[1].values()) + list(f[2].values()) + [f[3]] for f in fits]  # noqa: E731
        np.testing.assert_allclose(
            numbers(process["fits"]), numbers(one["fits"]), rtol=1e-12, atol=0
        )
        assert [f[4] for f in process["fits"]] == [f[4] for f in one["fits"]]  # iterations
    _equal(p0["saved"], one["saved"], "saved")  # process 0 wrote the file
    assert not p0["partial_left"] and not p1["partial_left"]


def test_one_process_reports_the_command_and_one_process_digests_nothing(runs):
    one, (p0, p1) = runs
    assert one["cli"][0] == 0 and one["cli"][2] == "" and one["cli"][1].count("\n") == 1
    assert p0["cli"] == one["cli"]  # the same JSON, from process 0 alone
    assert p1["cli"] == (0, "", "")
    assert one["digests"] == 0 and p0["digests"] == p1["digests"] == 1  # the batch fit's inputs


def test_processes_given_different_sweeps_are_refused(runs):
    _, (p0, p1) = runs
    for process in (p0, p1):
        assert "different sweeps" in process["mismatch"]
