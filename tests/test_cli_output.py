"""``--out`` after a failure and after a killed run.

* a run that fails leaves no ``--out`` folder it created;
* staging folders ``.stance-<pid>-*`` of processes that no longer run are removed by the next run
  into the same folder; those of a running process are kept.
"""

import os
import subprocess
import sys

from stance_jax.cli import main
from stance_jax.cli._common import STAGING_PREFIX


def test_a_failed_run_leaves_no_out_folder(tmp_path, capsys):
    out = tmp_path / "new" / "run"
    code = main(["simulate", "--duration", "5", "--max-steps", "3", "--out", str(out), "--json"])
    assert code == 1, capsys.readouterr()
    assert not out.exists() and (tmp_path / "new").exists()  # parents are left alone
    kept = tmp_path / "kept"
    kept.mkdir()
    assert main(["simulate", "--duration", "5", "--max-steps", "3", "--out", str(kept)]) == 1
    assert kept.is_dir() and not any(kept.iterdir())  # a folder that was there stays


def test_staging_of_dead_runs_is_cleaned(tmp_path, capsys):
    finished = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    dead = tmp_path / f"{STAGING_PREFIX}{int(finished.stdout)}-abc"
    live = tmp_path / f"{STAGING_PREFIX}{os.getpid()}-def"
    for folder in (dead, live):
        folder.mkdir()
        (folder / "trajectory.csv").write_text("half-written\n")
    assert main(["simulate", "--duration", "1", "--out", str(tmp_path), "--json"]) == 0, (
        capsys.readouterr()
    )
    assert not dead.exists() and live.exists()
    assert (tmp_path / "trajectory.csv").exists()
