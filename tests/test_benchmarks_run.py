"""benchmarks/run.py keeps going past a failing case, and its bigsweep case interrupts on an event.

A case that raises is recorded (``errors`` in the results JSON, ``failed_cases`` in the headline,
exit status 1 at the end) while the other cases' results are kept and printed: once the bigsweep
case's error at the end of a quick run discarded the whole run's headline.  The bigsweep case
sends its SIGINT once the sweep's first chunk is checkpointed (not after a time sized for a loaded
machine), with SIGINT's default action restored in the child, which a background start would
leave ignoring it.  Neither test runs a real case; run.py imports without the peers (casadi)."""

import importlib.util
import json
import signal
import sys
import time
import warnings

import jax
import pytest

from conftest import ROOT


def _module(name: str):
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        yield _module("run")
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


GRAD = json.loads((ROOT / "benchmarks" / "results_quick.json").read_text())["grad"]
"""A grad case's results as a quick run recorded them."""


def test_a_failing_case_keeps_the_other_cases_results(bench, monkeypatch, tmp_path, capsys):
    def bigsweep(quick):
        raise RuntimeError("the sweep to be interrupted ran to its end (66 s; no checkpoint)")

    monkeypatch.setattr(bench, "case_grad", lambda quick: dict(GRAD))
    monkeypatch.setattr(bench, "case_bigsweep", bigsweep)
    out = tmp_path / "results.json"
    assert bench.main(["--quick", "--json", "--cases", "grad,bigsweep", "--out", str(out)]) == 1
    captured = capsys.readouterr()
    headline = json.loads(captured.out.splitlines()[-1])
    assert headline == {
        "grad_over_forward": round(GRAD["grad_over_forward"], 4),
        "grad_speedup_vs_fd": round(GRAD["speedup_vs_fd"], 4),
        "grad_speedup_vs_casadi_fsens": round(GRAD["speedup_vs_casadi_fsens"], 4),
        "failed_cases": ["bigsweep"],
    }
    results = json.loads(out.read_text())
    assert results["grad"] == GRAD and "bigsweep" not in results
    message = "RuntimeError: the sweep to be interrupted ran to its end (66 s; no checkpoint)"
    assert results["errors"] == {"bigsweep": message}
    assert results["headline"] == headline
    assert f"run.py: case bigsweep failed: {message}" in captured.err.splitlines()
    markdown = out.with_suffix(".md").read_text()
    assert f"**Case bigsweep failed**: {message}" in markdown and "### Gradient" in markdown
    assert not (tmp_path / "results.partial.json").exists()


def test_a_failing_report_keeps_the_results_and_the_headline(bench, monkeypatch, tmp_path, capsys):
    """A case whose results the markdown cannot show (here: the grad case's loss missing) is
    reported as the markdown's failure; the results file and the headline are still written."""
    monkeypatch.setattr(
        bench, "case_grad", lambda quick: {k: v for k, v in GRAD.items() if k != "loss"}
    )
    out = tmp_path / "results.json"
    assert bench.main(["--quick", "--cases", "grad", "--out", str(out)]) == 1
    headline = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert headline["failed_cases"] == ["markdown"] and "grad_over_forward" in headline
    results = json.loads(out.read_text())
    assert results["errors"] == {"markdown": "KeyError: 'loss'"} and results["headline"] == headline
    assert not out.with_suffix(".md").exists()


def test_the_sweep_case_without_its_sim_case_fails_alone(bench, monkeypatch, tmp_path, capsys):
    def sim(quick):
        raise ValueError("no CVODES")

    monkeypatch.setattr(bench, "case_sim", sim)
    monkeypatch.setattr(bench, "case_grad", lambda quick: dict(GRAD))
    out = tmp_path / "r.json"
    assert bench.main(["--quick", "--cases", "sim,sweep,grad", "--out", str(out)]) == 1
    results = json.loads(out.read_text())
    assert results["errors"] == {
        "sim": "ValueError: no CVODES",
        "sweep": "RuntimeError: the sim case, which it takes its tolerances from, failed",
    }
    assert results["grad"] == GRAD and results["headline"]["failed_cases"] == ["sim", "sweep"]
    capsys.readouterr()


CHILD = """
import pathlib, sys, time
try:
    pathlib.Path(sys.argv[1]).write_text("checkpoint")   # the event: at once, on any machine
    time.sleep(20)                                          # the rest of the sweep
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_the_interrupt_follows_the_checkpoint_even_when_sigint_is_ignored(bench, tmp_path):
    multiprocess = sys.modules["multiprocess"]
    flag = tmp_path / "chunk_000000.npz"
    jax.numpy.zeros(1).block_until_ready()  # JAX's threads run, as in the benchmark
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as under `nohup ... &`
    try:
        start = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            run = multiprocess._run(
                [sys.executable, "-c", CHILD, str(flag)], None, stop_when=flag.exists
            )
    finally:
        signal.signal(signal.SIGINT, previous)
    assert [str(w.message) for w in caught] == []  # no fork of this multithreaded JAX process
    assert run["returncode"] == 130 and run["sigint_at_s"] is not None, run
    assert time.perf_counter() - start < 15 and run["sigint_at_s"] < 10, run
