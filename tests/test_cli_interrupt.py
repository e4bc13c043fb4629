"""Ctrl-C and progress.

* SIGINT at work exits 130 with one line and leaves nothing half-written (a real signal sent to a
  real ``python -m stance_jax`` process once it has started working);
* progress reaches stderr when it is not a terminal — a plain line every
  ``$STANCE_PROGRESS_INTERVAL`` seconds — for sweeps (the Ctrl-C test reads them from a pipe) and
  fits, and ``--quiet`` turns it off (fits here; sweeps in test_cli_concurrency's checkpoint test).

The tests set the SIGINT disposition they need themselves, so that they test the command and not the
shell that started pytest (a background job of a non-interactive shell, ``nohup`` and some CI
runners start it with SIGINT ignored, which every child inherits).
"""

import os
import pathlib
import signal
import subprocess
import sys

import numpy as np
import pytest

from stance_jax.cli import main
from stance_jax.io.exclusive import interrupts_deferred
from stance_jax.progress import INTERVAL_VARIABLE, Heartbeat, on_terminal


def _small(points=3):
    """A sweep of ``points`` one-point chunks (1 s, full model: the compiled chunk of
    test_cli_concurrency)."""
    return [
        "sweep",
        "--stiffness-scale",
        f"0.8:1.2:{points}",
        "--duration",
        "1",
        "--chunk-size",
        "1",
        "--model",
        "full",
    ]


def _with_sigint(disposition: str, command: list[str]) -> list[str]:
    """Argv that runs ``command`` with SIGINT at ``disposition`` (``"SIG_DFL"`` or ``"SIG_IGN"``): a
    Python that sets it and execs ``command``, so the process signalled is ``command`` itself."""
    code = (
        "import os, signal, sys; signal.signal(signal.SIGINT, getattr(signal, sys.argv[1])); "
        "os.execv(sys.argv[2], sys.argv[2:])"
    )
    return [sys.executable, "-c", code, disposition, *command]


def _start(argv, interval=0.2, sigint="SIG_DFL"):
    env = dict(os.environ, **{INTERVAL_VARIABLE: str(interval)})
    command = _with_sigint(sigint, [sys.executable, "-m", "stance_jax", *argv])
    return subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _signal_when(proc, started) -> None:
    """Send SIGINT once a stderr line satisfies ``started``."""
    for line in proc.stderr:
        if started(line):
            proc.send_signal(signal.SIGINT)
            return
    pytest.fail(f"the command ended (status {proc.wait()}) before it was seen working")


def _interrupt_when(proc, started) -> list[str]:
    """Send SIGINT once a stderr line satisfies ``started``; the stderr lines that followed it."""
    _signal_when(proc, started)
    after = proc.stderr.read().splitlines()
    assert proc.wait(timeout=300) == 130, after
    return after


def test_ctrl_c_during_a_simulation_exits_130_and_writes_nothing(tmp_path):
    out = tmp_path / "run"
    proc = _start(["simulate", "--duration", "1", "--out", str(out)])
    after = _interrupt_when(proc, lambda line: line.startswith("simulating"))
    assert after == ["stance simulate: interrupted; nothing half-written is left"]
    assert proc.stdout.read() == ""
    assert not out.exists()  # the folder this run created is gone: no staging, no partial file


def test_ctrl_c_during_a_sweep_keeps_only_finished_chunks(tmp_path):
    path = tmp_path / "grid.nc"
    proc = _start(_small(400) + ["--out", str(path)])
    seen = []

    def working(line):
        seen.append(line)
        return line.startswith("sweep: ") and not line.startswith("sweep: 0/")

    after = _interrupt_when(proc, working)
    assert seen[-1].startswith("sweep: ") and "/400 points, " in seen[-1] and " elapsed" in seen[-1]
    assert [line for line in after if not line.startswith("sweep: ")] == [
        "stance sweep: interrupted; nothing half-written is left"
    ]
    assert not path.exists()
    partial = tmp_path / "grid.nc.partial"
    names = sorted(p.name for p in partial.iterdir())
    chunks = [n for n in names if n.startswith("chunk_")]
    assert names == chunks + ["sweep.json"] and 1 <= len(chunks) < 400  # no lock, no temporary file
    for name in chunks:  # every chunk left is complete
        with np.load(partial / name) as data:
            assert data["ok"].shape == (1,) and bool(data["ok"][0])


@pytest.fixture
def sigint_raises():
    """Python's own SIGINT handler (KeyboardInterrupt) for the test, whatever pytest inherited."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


def test_an_interrupt_inside_interrupts_deferred_arrives_after_the_block(sigint_raises):
    finished = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            finished.append("the block ran to its end")
    assert finished == ["the block ran to its end"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_an_ignored_sigint_stays_ignored_inside_interrupts_deferred():
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with interrupts_deferred():
            os.kill(os.getpid(), signal.SIGINT)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_command_started_with_sigint_ignored_honours_it(tmp_path):
    """What ``nohup`` asks for: SIGINT does not stop the command, which finishes and writes its
    files."""
    out = tmp_path / "run"
    proc = _start(["simulate", "--duration", "1", "--out", str(out)], sigint="SIG_IGN")
    _signal_when(proc, lambda line: line.startswith("simulating"))
    assert proc.wait(timeout=300) == 0, proc.stderr.read()
    assert (out / "trajectory.csv").is_file()


@pytest.mark.slow  # ~1 min: a nested pytest compiles a simulation and a sweep
def test_the_interrupt_tests_pass_when_pytest_inherits_an_ignored_sigint():
    selection = "ctrl_c or interrupts_deferred or honours"
    pytest_argv = [
        sys.executable,
        "-m",
        "pytest",
        "-q",
        "-p",
        "no:cacheprovider",
        "-p",
        "no:xdist",
        __file__,
        "-k",
        selection,
    ]
    done = subprocess.run(
        _with_sigint("SIG_IGN", pytest_argv),
        capture_output=True,
        text=True,
        timeout=900,
        cwd=pathlib.Path(__file__).parents[1],
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert done.stdout.splitlines()[-1].startswith("5 passed"), done.stdout[-1000:]


def test_heartbeat_lines_count_elapsed_and_left():
    import io
    import time

    stream = io.StringIO()
    with Heartbeat(
        "sweep", total=100, unit="points", initial=20, stream=stream, interval=0.05
    ) as beat:
        time.sleep(0.02)
        beat.update(40)
        time.sleep(0.2)
    lines = stream.getvalue().splitlines()
    assert len(lines) >= 2 and lines[-1].startswith(
        "sweep: 60/100 points, 0 s elapsed, ~0 s left"
    ), lines
    time.sleep(0.15)
    assert stream.getvalue().splitlines() == lines  # stopped with the block


def test_starting_a_kernel_does_not_make_a_pipe_a_notebook(monkeypatch):
    """``jupyter_client`` imports ``ipykernel`` when it looks up the kernel a notebook test starts;
    the test process is still no notebook, and its progress goes to a pipe as heartbeat lines."""
    import io
    import types

    kernelspec = pytest.importorskip("jupyter_client.kernelspec")
    pytest.importorskip("ipykernel")
    kernelspec.KernelSpecManager().get_kernel_spec("python3")
    assert "ipykernel" in sys.modules
    assert not on_terminal(io.StringIO())
    kernel_shell = types.SimpleNamespace(config={"IPKernelApp": {}})
    monkeypatch.setitem(
        sys.modules, "IPython", types.SimpleNamespace(get_ipython=lambda: kernel_shell)
    )
    assert on_terminal(io.StringIO())


@pytest.mark.slow  # compiles a stochastic fit
def test_fit_progress_reaches_a_pipe_and_quiet_silences_it(tmp_path, monkeypatch, capsys):
    rng = np.random.default_rng(0)
    angle = np.zeros(400)
    for i in range(2, len(angle)):  # a lightly damped AR(2) sway, ~0.3 Hz at 20 Hz
        angle[i] = 1.9 * angle[i - 1] - 0.905 * angle[i - 2] + 1e-4 * rng.standard_normal()
    trace = tmp_path / "sway.csv"
    np.savetxt(
        trace,
        np.column_stack([np.arange(len(angle)) * 0.05, angle]),
        delimiter=",",
        header="time_s,angle_rad",
        comments="",
        fmt="%.12g",
    )
    monkeypatch.setenv(INTERVAL_VARIABLE, "0.05")
    argv = ["fit", str(trace), "--objective", "stochastic", "--free", "stiffness_scale", "--json"]
    assert main(argv) == 0
    body, *err = capsys.readouterr().err.splitlines()
    assert body.startswith("body: thesis (75 kg")  # the informational line of a trace without one
    assert err and all(
        line.startswith("fit: fitting") and line.endswith(" elapsed") for line in err
    ), err
    assert main(argv + ["--quiet"]) == 0
    assert capsys.readouterr().err == ""
