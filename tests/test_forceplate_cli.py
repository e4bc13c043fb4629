"""The force-plate reader's offset removal and minimum kept fraction from the command line
(``stance fit --force-offset``, ``--min-kept-fraction``), on a synthetic recording: a dual-plate
table of a known sway with a 1-N offset on one plate's shear, which the default offset removal
takes out and which, left in (``--force-offset none``), keeps the zero-point integration to 30 %
of the record."""

import warnings

import numpy as np
import pytest

from stance_jax import io
from stance_jax.cli import main
from test_io import FORCEPLATE_HEADER, forceplate_rows, sway, write_table

OFFSET_N = 1.0
"""Added to the dominant plate's Fap: 0.014 m/s^2 of false acceleration for 72 kg."""


@pytest.fixture
def offset_plate(tmp_path):
    t = np.arange(3001) / 100.0
    rows = forceplate_rows(t, *sway(t))
    rows[:, 1] += OFFSET_N
    return write_table(tmp_path / "offset.tsv", FORCEPLATE_HEADER, rows, "\t", "%.9f")


def _read(path, **options):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return io.read_forceplate(path, height_m=1.7, **options)


@pytest.fixture
def no_fit(monkeypatch):
    """``stance fit`` stops after reading: the fit's FitError (status 2, one line) says what the
    reader returned."""
    import fit

    def stop(trace, *args, **kwargs):
        removed = trace.metadata["removed"]
        raise fit.FitError(
            f"read {len(trace.time_s)} samples, offset {removed['force_offset_n']:.6f} N, "
            f"trend {removed['force_trend_n_per_s']:.6f} N/s"
        )

    monkeypatch.setattr(fit, "fit_trace", stop)


def _expected(trace) -> list[str]:
    removed = trace.metadata["removed"]
    return [f"stance fit: warning: {w}" for w in trace.metadata["warnings"]] + [
        f"stance fit: error: read {len(trace.time_s)} samples, offset "
        f"{removed['force_offset_n']:.6f} N, trend {removed['force_trend_n_per_s']:.6f} N/s"
    ]


def test_force_offset_and_min_kept_fraction_reach_the_reader(offset_plate, no_fit, capsys):
    argv = ["fit", str(offset_plate), "--height", "1.7", "--objective", "stochastic", "--quiet"]

    assert main(argv) == 2  # the default, "auto": the offset is removed
    default = _read(offset_plate)
    assert default.metadata["removed"]["force_offset_n"] == pytest.approx(-OFFSET_N, abs=0.02)
    assert capsys.readouterr().err.splitlines() == _expected(default)

    assert main(argv + ["--force-offset", "linear"]) == 2  # the trend too: 2990 samples
    linear = _read(offset_plate, force_offset="linear")
    assert len(linear.time_s) != len(default.time_s) and linear.metadata["warnings"] == []
    assert capsys.readouterr().err.splitlines() == _expected(linear)

    assert main(argv + ["--force-offset", "none"]) == 2  # left in: 30 % kept, refused
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"stance fit: error: {offset_plate}: only 9.13 s of the 30 s recording (30.4 %) can be "
        "used: the horizontal force crosses zero only between t = 8.667 and 17.8 s, and the "
        "zero-point integration fixes the CoM only there; pass --min-kept-fraction 0.30 or less "
        "to accept it"
    ], err

    assert main(argv + ["--force-offset", "none", "--min-kept-fraction", "0.3"]) == 2  # accepted
    kept = _read(offset_plate, force_offset=None, min_kept_fraction=0.3)
    assert len(kept.time_s) == 914 and kept.metadata["removed"]["force_offset_n"] == 0.0
    err = capsys.readouterr().err.splitlines()
    assert err == _expected(kept) and "less than 50% is kept" in err[-2], err


@pytest.mark.parametrize(
    "options, message",
    [
        (
            ["--min-kept-fraction", "-0.1"],
            "argument --min-kept-fraction: '-0.1': expected a fraction from 0 to 1",
        ),
        (["--min-kept-fraction", "nan"], "argument --min-kept-fraction: 'nan' is not finite"),
        (
            ["--force-offset", "quadratic"],
            "argument --force-offset: invalid choice: 'quadratic' "
            "(choose from 'auto', 'mean', 'linear', 'none')",
        ),
    ],
)
def test_bad_reader_options_are_one_line_at_once(offset_plate, no_fit, capsys, options, message):
    try:
        status = main(["fit", str(offset_plate), "--height", "1.7", *options])
    except SystemExit as exit:  # refused by argparse
        status = exit.code
    assert status == 2
    assert capsys.readouterr().err.splitlines() == [f"stance fit: error: {message}"]
