"""``stance sweep``'s output and reporting: an ``--out`` that is a directory is refused before any
work, with or without ``--overwrite`` (it was swept, then failed writing ``.<name>.<pid>.tmp``);
under ``jax.distributed`` only process 0 prints the result and its lines, and a sweep on one
process computes no cross-process digest (the collective runs only with several processes)."""

import json

import pytest

from stance_jax import processes
from stance_jax import sweep as sw
from stance_jax.cli import main

SMALL = ["sweep", "--stiffness-scale", "0.9:1:2", "--duration", "1", "--model", "full"]


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_an_out_that_is_a_directory_is_refused_before_any_work(
    tmp_path, capsys, monkeypatch, overwrite
):
    monkeypatch.setattr(
        sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("swept onto a directory")
    )
    out = tmp_path / "grid.nc"
    out.mkdir()
    assert main(SMALL + ["--out", str(out), *overwrite]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [
        f"stance sweep: error: output {out} is a directory; expected a .nc or .csv file name"
    ]
    assert [p.name for p in tmp_path.iterdir()] == ["grid.nc"]  # no grid.nc.partial left
    with pytest.raises(sw.SweepError, match=f"^output {out} is a directory; expected a .nc"):
        sw.sweep({"stiffness_scale": [1.0]}, duration=1.0, path=out, overwrite=True)


def test_only_process_0_reports_and_one_process_digests_nothing(capsys, monkeypatch):
    """About 30 s (one compilation). The command on process 0 of 1 prints its lines and JSON; the
    same command where ``processes.layout()`` says process 1 of 2 prints nothing (the sweep itself
    runs on this one process: its chunks and numbers are those of process 0)."""

    def collective(*args):
        pytest.fail(f"a cross-process collective on one process: {args}")

    monkeypatch.setattr(processes, "check_same", collective)
    monkeypatch.setattr(processes, "allgather", collective)
    monkeypatch.setattr(processes, "barrier", collective)
    monkeypatch.setenv("STANCE_PROGRESS_INTERVAL", "1000")  # no progress lines while compiling
    assert main(SMALL + ["--json"]) == 0
    lead = capsys.readouterr()
    result = json.loads(lead.out)
    assert result["n_points"] == 2 and result["failed_points"] == 0
    err = lead.err.splitlines()
    assert err[0].startswith("sweeping 2 point(s) over stiffness_scale: 1 s each") and err[1:] == [
        "model: full (full model requested)"
    ], err
    monkeypatch.setattr(processes, "layout", lambda: (1, 2))
    assert main(SMALL + ["--json"]) == 0
    assert capsys.readouterr() == ("", "")
