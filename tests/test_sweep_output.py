"""``stance sweep``'s output and reporting: an ``--out`` that is a directory is refused before any
work, with or without ``--overwrite`` (it was swept, then failed writing ``.<name>.<pid>.tmp``);
under ``jax.distributed`` only process 0 prints the result and its lines, and a sweep on one
process computes no cross-process digest (the collective runs only with several processes); a
start outside the fall criterion's limits (upside down included) is refused before any work, for
the base parameters or the first swept point it fells, and ``--fall-angle`` is the command's fall
criterion as it is ``stance simulate``'s."""

import json

import pytest

import stance_jax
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


# ---------------------------------------------------------------- a start outside the fall limits

BASE_LIMITS = "expected a lean between -0.09181 and 0.1482 rad (base of support)"
"""The thesis set's base of support (h = 0.87 m, heel 79.8 mm, toe 128.5 mm)."""


@pytest.mark.parametrize(
    "axes, alpha0, message",
    [
        (
            {"stiffness_scale": [1.0]},
            3.0,
            f"alpha0 = 3.0 rad starts the body fallen; {BASE_LIMITS}",
        ),
        (
            {"stiffness_scale": [1.0]},
            -0.1,
            f"alpha0 = -0.1 rad starts the body fallen; {BASE_LIMITS}",
        ),
        (  # the taller body's toe is nearer in angle: 0.064 rad
            {"h": [0.87, 2.0]},
            0.1,
            "sweep point {'h': 2.0}: alpha0 = 0.1 rad starts the body fallen; expected a lean "
            "between -0.03989 and 0.06428 rad (base of support)",
        ),
        (  # upside down: sin(3) puts the centre of mass 0.12 m in front, within the toe
            {"h": [0.87, 0.9]},
            3.0,
            f"sweep point {{'h': 0.87}}: alpha0 = 3.0 rad starts the body fallen; {BASE_LIMITS}",
        ),
    ],
)
def test_a_start_outside_the_fall_limits_is_refused_before_any_work(
    monkeypatch, axes, alpha0, message
):
    monkeypatch.setattr(sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("swept it"))
    with pytest.raises(sw.SweepError) as error:
        sw.sweep(axes, duration=1.0, alpha0=alpha0, progress=False)
    assert str(error.value) == message
    base = stance_jax.thesis_parameters()  # falls=None: no start is a fall
    assert sw.run.check_start(sw.grid.Plan.from_axes(axes, base, 0), base, alpha0, None) is None


@pytest.mark.parametrize(
    "options, message",
    [
        (["--alpha0", "3"], f"alpha0 = 3.0 rad starts the body fallen; {BASE_LIMITS}"),
        (
            ["--fall-angle", "0.005"],
            "alpha0 = 0.01 rad starts the body fallen; expected a lean between -0.005 and 0.005 "
            "rad (angle limit)",
        ),
        (
            ["--fall-angle", "2"],
            "argument --fall-angle: '2' is not below pi/2 = 1.5708 rad (the body horizontal: a "
            "start beyond it is upside down)",
        ),
    ],
)
def test_cli_start_and_fall_angle_refusals_are_one_line(capsys, monkeypatch, options, message):
    monkeypatch.setattr(sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("swept it"))
    try:
        status = main(SMALL + options)
    except SystemExit as exit:  # refused by argparse
        status = exit.code
    assert status == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [f"stance sweep: error: {message}"]


def test_cli_fall_angle_is_the_sweeps_fall_criterion(capsys):
    """About 30 s (one compilation). 10 % stiffness leans past 0.02 rad at 0.5575 s, as
    ``sweep(falls=AngleLimit(0.02, 0.003))`` finds in tests/test_sweep.py (past the toe: 1.43 s)."""
    argv = ["sweep", "--stiffness-scale", "0.1:0.1:1", "--duration", "2", "--model", "full"]
    assert main(argv + ["--fall-angle", "0.02", "--json", "--quiet"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["falls"] == {
        "kind": "angle_limit",
        "forward_limit_rad": 0.02,
        "backward_limit_rad": 0.02,
    }
    [point] = result["points"]
    assert result["fallen_points"] == 1 and point["fell"] is True
    assert point["fall_time_s"] == pytest.approx(0.5575, abs=1e-3)
