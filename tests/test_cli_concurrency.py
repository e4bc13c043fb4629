"""One writer per output: ``--out`` folders and a sweep's ``.partial/`` are
locked, a second writer is refused naming the first's pid, a killed holder releases its lock;
``--out`` somewhere unwritable is one line and exit 2; an unreadable checkpoint is computed again.

The holder is a second real process (``fcntl.flock`` locks belong to an open file of a process): a
small script (:data:`HOLD`) that takes the lock exactly as a run does and writes a file, so the
second writer meets it at a known moment.
"""

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from stance_jax import sweep as sw
from stance_jax.cli import main
from stance_jax.cli._common import LOCK_NAME
from stance_jax.model import FullModel
from stance_jax.progress import INTERVAL_VARIABLE
from stance_jax.sweep.store import LOCK_NAME as SWEEP_LOCK
from stance_jax.sweep.store import CheckpointWarning

HOLD = """
import pathlib, sys
from stance_jax.io.exclusive import exclusive_lock
folder = pathlib.Path(sys.argv[1])
folder.mkdir(parents=True, exist_ok=True)
with exclusive_lock(folder, sys.argv[2]):
    (folder / "trajectory.csv").write_text("the first writer's file\\n")
    print("locked", flush=True)
    sys.stdin.read()          # hold until the test closes stdin (or kills this process)
"""


def _holder(folder, lock_name):
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLD, str(folder), lock_name],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline() == "locked\n"
    return proc


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_second_writer_of_an_out_folder_is_refused_and_a_killed_holder_releases_it(
    tmp_path, capsys
):
    out = tmp_path / "run"
    holder = _holder(out, LOCK_NAME)
    try:
        assert (
            main(["simulate", "--duration", "1", "--out", str(out), "--overwrite", "--json"]) == 2
        )
        line = _one_line(capsys)
        assert line.startswith("stance simulate: error: --out:") and f"pid {holder.pid})" in line, (
            line
        )
        assert (
            out / "trajectory.csv"
        ).read_text() == "the first writer's file\n"  # not overwritten
        assert sorted(p.name for p in out.iterdir()) == [
            LOCK_NAME,
            "trajectory.csv",
        ]  # no staging left
    finally:
        holder.kill()
        holder.wait()
    # killed with its lock file still there: the kernel released the lock, the next run takes it
    assert (out / LOCK_NAME).exists()
    assert main(["simulate", "--duration", "1", "--out", str(out), "--overwrite", "--json"]) == 0, (
        capsys.readouterr()
    )
    assert sorted(p.name for p in out.iterdir()) == [
        "simulation.png",
        "trajectory.csv",
    ]  # lock file removed
    assert np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)["alpha_rad"][
        0
    ] == pytest.approx(0.01)


def test_a_second_writer_of_a_sweep_is_refused_from_python_and_the_command_line(tmp_path, capsys):
    path = tmp_path / "grid.nc"
    partial = tmp_path / "grid.nc.partial"
    holder = _holder(partial, SWEEP_LOCK.format(0))
    try:
        with pytest.raises(
            sw.SweepError,
            match=rf"grid.nc.partial is being written by another process \(pid {holder.pid}\)",
        ):
            sw.sweep({"stiffness_scale": [1.0]}, duration=1.0, path=path, progress=False)
        # without --quiet too, the refusal is the only line: no "sweeping ..." before it
        argv = ["sweep", "--stiffness-scale", "1:1:1", "--duration", "1", "--out", str(path)]
        assert main(argv) == 2
        line = _one_line(capsys)
        assert line.startswith(
            f"stance sweep: error: output {path}: {partial} is being written by "
            f"another process (pid {holder.pid})"
        ), line
        assert not path.exists() and (partial / "trajectory.csv").exists()
    finally:
        holder.stdin.close()  # a holder that ends normally removes its lock file
        assert holder.wait(timeout=60) == 0
    assert sorted(p.name for p in partial.iterdir()) == ["trajectory.csv"]


def test_a_second_lock_within_one_process_is_refused_and_a_released_lock_is_taken_again(tmp_path):
    """flock belongs to an open file, so a second ``exclusive_lock`` in the same process is refused
    too."""
    from stance_jax.io.exclusive import OutputLocked, exclusive_lock

    with exclusive_lock(tmp_path, "x.lock"):
        with pytest.raises(OutputLocked, match=rf"pid {os.getpid()}\)"):
            with exclusive_lock(tmp_path, "x.lock"):
                pass
    assert list(tmp_path.iterdir()) == []
    with exclusive_lock(tmp_path, "x.lock") as lock:  # released: taken again
        assert lock.read_text().split()[0] == str(os.getpid())


@pytest.mark.parametrize("command", [["simulate", "--duration", "1"], ["linearise"]])
def test_out_somewhere_unwritable_is_one_line_and_leaves_nothing(tmp_path, capsys, command):
    regular = tmp_path / "file"
    regular.write_text("x")
    cases = {
        "/proc/x": "cannot create the folder (No such file or directory)",
        str(regular / "sub"): f"{regular} is a file, expected a folder",
        str(regular): f"{regular} is a file, expected a folder",
        "/sys": "cannot write there (Permission denied)",
    }  # exists, read-only even for root
    for out, message in cases.items():
        assert main([*command, "--out", out, "--json"]) == 2
        assert _one_line(capsys) == f"stance {command[0]}: error: --out {out}: {message}"
        assert capsys.readouterr().out == ""
    assert [p.name for p in tmp_path.iterdir()] == ["file"] and not pathlib.Path("/proc/x").exists()


def test_sweep_out_somewhere_unwritable_is_one_line(tmp_path, capsys):
    regular = tmp_path / "file"
    regular.write_text("x")
    for out in ("/proc/x.nc", str(regular / "grid.nc")):
        assert (
            main(
                ["sweep", "--stiffness-scale", "1:1:1", "--duration", "1", "--out", out, "--quiet"]
            )
            == 2
        )
        assert _one_line(capsys).startswith(
            f"stance sweep: error: output {out}: cannot write its checkpoints"
        )
    assert [p.name for p in tmp_path.iterdir()] == ["file"]


SMALL = [
    "sweep",
    "--stiffness-scale",
    "0.8:1.2:3",
    "--duration",
    "1",
    "--chunk-size",
    "1",
    "--model",
    "full",
]
"""A three-chunk sweep; tests/test_cli_interrupt.py uses the same compiled chunk (size 1, 1 s,
full model)."""


def test_a_truncated_checkpoint_is_computed_again_with_a_warning(tmp_path, capsys, monkeypatch):
    """Chunks are only a cache of deterministic numbers: a damaged one (cut short, as by a full disk
    or a copy) is computed again rather than refusing the resume.  (With ``--quiet`` and a progress
    line due every 10 ms, the warning is all that reaches stderr.)"""
    monkeypatch.setenv(INTERVAL_VARIABLE, "0.01")
    path = tmp_path / "grid.nc"
    assert main(SMALL + ["--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err == ""
    fresh = json.loads(captured.out)["points"]
    axes, options = (
        {"stiffness_scale": np.linspace(0.8, 1.2, 3)},
        {"duration": 1.0, "chunk_size": 1, "model": FullModel(), "progress": False},
    )
    assert sw.sweep(axes, **options, path=path, max_chunks=2) is None
    chunk = path.with_name("grid.nc.partial") / "chunk_000001.npz"
    chunk.write_bytes(chunk.read_bytes()[:100])  # a truncated file (np.load: BadZipFile)
    with pytest.warns(CheckpointWarning, match="chunk_000001.npz: unreadable checkpoint"):
        assert sw.sweep(axes, **options, path=path, max_chunks=0) is None
    assert main(SMALL + ["--out", str(path), "--json", "--quiet"]) == 0
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines() == [
        f"stance sweep: warning: {chunk}: unreadable checkpoint "
        "(BadZipFile: File is not a zip file); "
        f"its points are computed again"
    ]
    assert json.loads(captured.out)["points"] == fresh  # the numbers of an undamaged run
    assert path.exists() and not chunk.parent.exists()


def test_an_unreadable_manifest_is_refused_naming_the_file(tmp_path, capsys):
    partial = tmp_path / "grid.nc.partial"
    partial.mkdir()
    (partial / "sweep.json").write_text('{"digest": ')
    assert main(SMALL + ["--out", str(tmp_path / "grid.nc"), "--quiet"]) == 2
    assert _one_line(capsys) == (
        f"stance sweep: error: {partial / 'sweep.json'}: unreadable manifest; delete "
        f"{partial} or pass --overwrite"
    )
    with pytest.raises(
        sw.SweepError, match=r"unreadable manifest; delete .* or pass overwrite=True$"
    ):
        sw.sweep(
            {"stiffness_scale": [1.0]}, duration=1.0, path=tmp_path / "grid.nc", progress=False
        )


def test_a_sweep_inside_its_own_writer_lock_runs_and_another_thread_is_refused(tmp_path):
    """``store.writer`` is re-entrant within a thread (the command takes it before its progress
    line, then calls ``sweep``), and a second thread of the process is refused like a second
    process."""
    import threading

    from stance_jax.sweep.store import writer

    path = tmp_path / "grid.nc"
    refused = []

    def other_thread():
        try:
            with writer(path):
                pass
        except sw.SweepError as error:
            refused.append(str(error))

    with writer(path):
        with writer(path):
            names = [p.name for p in (tmp_path / "grid.nc.partial").iterdir()]
            assert names == [SWEEP_LOCK.format(0)]
        thread = threading.Thread(target=other_thread)
        thread.start()
        thread.join()
    assert len(refused) == 1 and f"(pid {os.getpid()})" in refused[0], refused
    assert list(tmp_path.iterdir()) == []  # the folder made for the lock is gone again
