"""Vectorised sweeps: one vmapped call against a loop, labelled results, failures, chunks, files,
CLI."""

import json
import re

import jax
import numpy as np
import pytest
import xarray as xr

import stance_jax
from stance_jax import sweep as sw
from stance_jax.analysis import linear
from stance_jax.analysis import simulation_metrics as metrics
from stance_jax.cli import main
from stance_jax.memory import MemoryLimitError
from stance_jax.model import FullModel
from stance_jax.model import params as P
from stance_jax.model.conditions import CONDITIONS
from stance_jax.model.falls import AngleLimit, BaseOfSupport
from stance_jax.model.perturbation import NoisePerturbation
from sweep_cases import CHAPTER7, STIFFNESS_LEVELS, conditions_sweep, failing_sweep, stiffness_sweep


def _assert_same(a: xr.Dataset, b: xr.Dataset, rtol=1e-10, atol=1e-12):
    assert set(a.data_vars) == set(b.data_vars)
    for name in a.data_vars:
        x, y = np.asarray(a[name].values), np.asarray(b[name].values)
        if x.dtype == bool or name == "num_steps":
            np.testing.assert_array_equal(x, y, err_msg=name)
        else:
            np.testing.assert_allclose(x, y, rtol=rtol, atol=atol, equal_nan=True, err_msg=name)


def test_six_conditions_in_one_call_equal_a_loop_over_conditions():
    ds = conditions_sweep()
    assert list(ds.condition.values) == list(CONDITIONS)
    assert ds.sizes["condition"] == 6 and ds.sizes["unit"] == 4 and ds.attrs["failed_points"] == 0
    for name in CONDITIONS:
        # one condition per call (plus a second seed so the chunk shape is the same)
        alone = sw.sweep(
            {"condition": [name], "seed": [CHAPTER7["seed"], CHAPTER7["seed"] + 1]}, **CHAPTER7
        )
        _assert_same(
            ds.sel(condition=name, drop=True),
            alone.sel(condition=name, seed=CHAPTER7["seed"], drop=True),
        )


def test_table_5_2_stiffness_levels_equal_the_damped_conditions():
    ds, by_condition = stiffness_sweep(), conditions_sweep()
    assert ds.stiffness_scale.values.tolist() == STIFFNESS_LEVELS
    for level, name in zip(STIFFNESS_LEVELS, ("damped-100", "damped-75", "damped-50", "damped-25")):
        assert CONDITIONS[name].stiffness_scale == level and CONDITIONS[name].damping_scale == 1.0
        _assert_same(
            ds.sel(stiffness_scale=level, drop=True), by_condition.sel(condition=name, drop=True)
        )


def test_linear_metrics_match_the_verified_facts_and_the_scaling_law():
    ds = conditions_sweep()
    full = ds.sel(condition="damped-100")
    # sway pair -0.013727 +- 6.51395i rad/s, static stiffness 2489.08 N m/rad (thesis parameters)
    assert float(full.linear_decay_rate_per_s) == pytest.approx(0.013727, abs=5e-7)
    assert float(full.sway_frequency_hz) * 2 * np.pi == pytest.approx(
        np.hypot(6.51395, 0.013727), abs=1e-5
    )
    assert float(full.sway_damping_ratio) == pytest.approx(0.013727 / 6.51396, rel=1e-4)
    assert float(full.static_stiffness_Nm_per_rad) == pytest.approx(2489.08, abs=0.01)
    # tissue forces are linear in the stiffness, gravity is not scaled: K(s) = s (K(1) + 2 g) - 2 g
    base = stance_jax.thesis_parameters()
    g2 = 2 * float(base.body.gravity_coefficient)
    k1 = float(full.static_stiffness_Nm_per_rad)
    for s in STIFFNESS_LEVELS:
        k = float(stiffness_sweep().sel(stiffness_scale=s).static_stiffness_Nm_per_rad)
        assert k == pytest.approx(s * (k1 + g2) - g2, rel=1e-9)
    # the fitted envelope decay of the sway agrees with the sway mode where the perturbation is
    # small next to the restoring torque (damped-100, minimal-damping)
    assert float(full.decay_rate_per_s) == pytest.approx(0.013727, rel=0.3)
    # the dominant frequency of the simulated sway is the sway mode's (within one bin, 1/20 Hz)
    np.testing.assert_allclose(
        ds.dominant_frequency_hz.values, ds.sway_frequency_hz.values, atol=0.05
    )
    assert ds.stable.values.tolist() == [True, True, True, True, False, True]


def test_parameter_grid_is_labelled_and_equals_direct_linearisation():
    base = stance_jax.thesis_parameters()
    grid = {"k_b_CD": [1.0e5, 2.0e5], "damping_scale": [1.0, 0.5]}
    ds = sw.sweep(grid, **CHAPTER7)
    assert ds.sizes["k_b_CD"] == 2 and ds.sizes["damping_scale"] == 2
    assert ds.peak_unit_torque_Nm.dims == ("k_b_CD", "damping_scale", "unit")
    direct_metrics = jax.jit(
        lambda k, c: metrics.linear_metrics(
            linear.state_space(P.set(base, "k_b_CD", k).scaled(1.0, c))
        )
    )
    for k in grid["k_b_CD"]:
        for c in grid["damping_scale"]:
            direct = direct_metrics(k, c)
            point = ds.sel(k_b_CD=k, damping_scale=c)
            for name in (
                "sway_frequency_hz",
                "linear_decay_rate_per_s",
                "static_stiffness_Nm_per_rad",
            ):
                assert float(point[name]) == pytest.approx(
                    float(direct[name]), rel=1e-10, abs=1e-12
                ), name
    # a stiffer calf unit, a stiffer ankle: the static stiffness rises with k_b_CD
    k = ds.static_stiffness_Nm_per_rad.sel(damping_scale=1.0).values
    assert k[1] > k[0]


def test_failed_points_are_flagged_with_nan_metrics():
    ds = failing_sweep()
    good, bad = ds.sel(condition="damped-100"), ds.sel(condition="stiffness-only")
    assert bool(good.ok) and not bool(bad.ok) and not bool(bad.solve_ok) and bool(bad.linear_ok)
    assert ds.attrs["failed_points"] == 1 and ds.ok.values.tolist() == [True, False, True, True]
    for name in metrics.TRAJECTORY_METRICS | metrics.LINEAR_METRICS:
        assert np.isnan(float(bad[name])), name
        assert np.isfinite(float(good[name])), name
    assert np.all(np.isnan(bad.peak_unit_torque_Nm.values))
    # the noise torque moved the damped points off the unperturbed free response, reproducibly per
    # seed
    assert (
        sw.metadata(ds)["perturbation"] == "noise" and sw.metadata(ds)["seed"] == CHAPTER7["seed"]
    )
    assert float(good.rms_sway_rad) != pytest.approx(
        float(conditions_sweep().sel(condition="damped-100").rms_sway_rad), rel=1e-3
    )


def test_chunks_are_checkpointed_and_a_rerun_resumes(tmp_path, monkeypatch):
    path = tmp_path / "levels.nc"
    axes = {"stiffness_scale": STIFFNESS_LEVELS}
    assert (
        sw.sweep(axes, **CHAPTER7, path=path, max_chunks=1) is None
    )  # "interrupted" after one chunk
    partial = tmp_path / "levels.nc.partial"
    assert (
        sorted(p.name for p in partial.glob("chunk_*.npz")) == ["chunk_000000.npz"]
        and not path.exists()
    )
    # a different sweep cannot reuse these chunks
    with pytest.raises(sw.SweepError, match="different sweep"):
        sw.sweep(axes, **(CHAPTER7 | {"seed": 8}), path=path)
    calls = []
    original = sw.evaluate.run_chunk
    monkeypatch.setattr(
        sw.evaluate,
        "run_chunk",
        lambda plan, base, start, *a: calls.append(start) or original(plan, base, start, *a),
    )
    ds = sw.sweep(axes, **CHAPTER7, path=path)
    assert calls == [2]  # only the missing chunk ran
    _assert_same(ds, stiffness_sweep(), rtol=0, atol=0)
    assert path.exists() and not partial.exists()
    _assert_same(sw.load(path), ds, rtol=0, atol=0)
    with pytest.raises(sw.SweepError, match="exists"):
        sw.sweep(axes, **CHAPTER7, path=path)
    # an interrupted other sweep's chunks are discarded when asked to overwrite
    assert (
        sw.sweep(axes, **(CHAPTER7 | {"seed": 8}), path=path, overwrite=True, max_chunks=1) is None
    )
    assert path.exists() and len(list(partial.glob("chunk_*.npz"))) == 1
    assert sw.sweep(axes, **CHAPTER7, path=path, overwrite=True, max_chunks=0) is None
    assert not list(partial.glob("chunk_*.npz")) and (partial / "sweep.json").exists()


def test_a_manifest_another_process_wrote_first_is_checked_not_fatal(tmp_path, monkeypatch):
    """The processes of a jax.distributed sweep open ``<path>.partial/`` at once: one that finds the
    manifest written between its look and its own write checks that manifest (it raised
    FileExistsError and died, and the other process waited in the all-gather until jax.distributed's
    shutdown barrier gave up)."""
    from stance_jax.sweep import store

    partial = tmp_path / "grid.nc.partial"
    spec = {"axes": {"stiffness_scale": [0.7, 1.0]}, "seed": 0}
    write = store.write_text_atomic

    def another_process_first(their_spec):
        def racing(path, text, **options):
            write(path, json.dumps({"digest": store.digest(their_spec), "spec": their_spec}))
            write(path, text, **options)  # this process's write finds the file there

        return racing

    monkeypatch.setattr(store, "write_text_atomic", another_process_first(spec))
    assert store.open_partial(partial, spec) == {}
    assert json.loads((partial / "sweep.json").read_text())["digest"] == store.digest(spec)
    (partial / "sweep.json").unlink()
    monkeypatch.setattr(store, "write_text_atomic", another_process_first(spec | {"seed": 1}))
    with pytest.raises(sw.SweepError, match="different sweep"):
        store.open_partial(partial, spec)


@pytest.mark.parametrize("suffix", [".nc", ".csv"])
def test_save_and_load_round_trip(tmp_path, suffix):
    ds = conditions_sweep()
    path = tmp_path / f"conditions{suffix}"
    sw.save(ds, path)
    back = sw.load(path)
    _assert_same(back, ds, rtol=0, atol=0)
    assert list(back.condition.values) == list(ds.condition.values)
    assert sw.metadata(back) == sw.metadata(ds)
    assert sw.metadata(back)["perturbation"] == "thesis" and sw.metadata(back)["alpha0_rad"] == 2e-4
    with pytest.raises(FileExistsError):
        sw.save(ds, path)
    if suffix == ".csv":
        header = path.read_text().splitlines()[0].split(",")
        assert header[0] == "condition" and "peak_unit_torque_CD_Nm" in header


@pytest.mark.parametrize(
    "axes, error, message",
    [
        ({}, sw.SweepError, "at least one axis"),
        ({"stiffness_scale": []}, sw.SweepError, "empty range"),
        ({"stiffness_scale": [1.0, -0.5]}, sw.SweepError, "negative"),
        ({"k_q_CD": [1.0]}, sw.SweepError, "unknown sweep axis 'k_q_CD'"),
        ({"condition": ["damped-110"]}, sw.SweepError, "unknown condition"),
        ({"seed": [1.5]}, sw.SweepError, "integers"),
        ({"m": [70.0, float("nan")]}, sw.SweepError, "finite"),
        ({"d_AB": [0.1, 0.0]}, P.ParameterError, "d_AB.*must be positive"),
        (
            {"r_GH": [0.05837], "alpha_GH": [0.96, 0.2]},
            P.ParameterError,
            "unit GH .* no real positive length",
        ),
    ],
)
def test_bad_input_is_refused_before_compiling(monkeypatch, axes, error, message):
    monkeypatch.setattr(
        sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("compiled a bad sweep")
    )
    with pytest.raises(error, match=message):
        sw.sweep(axes, **CHAPTER7)


@pytest.mark.parametrize(
    "options, message",
    [
        (
            {"model": "reduced"},
            r"model 'reduced'; expected Auto\(\), FullModel\(\) or QuasiStaticModel\(\)",
        ),
        (
            {"perturbation": "thesis"},
            r"perturbation 'thesis'; expected None, ThesisPerturbation\(\) or NoisePerturbation",
        ),
        (
            {"settings": "rodas5"},
            r"settings 'rodas5'; expected None, a stance_jax.solver.SolverSettings or ExpAB2",
        ),
        ({"perturbation": NoisePerturbation(cutoff_hz=0.01)}, "below the frequency resolution"),
        (
            {"falls": "toe"},
            r"falls 'toe'; expected None, BaseOfSupport\(...\) or AngleLimit\(...\)",
        ),
    ],
)
def test_options_that_are_not_values_of_the_right_type_are_refused_before_compiling(
    monkeypatch, options, message
):
    monkeypatch.setattr(
        sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("compiled a bad sweep")
    )
    with pytest.raises(sw.SweepError, match=message):
        sw.sweep({"stiffness_scale": STIFFNESS_LEVELS}, **(CHAPTER7 | options))


@pytest.mark.parametrize(
    "text, message",
    [
        ("1:0.5:3", "reversed"),
        ("0.5:1:0", "N = 0"),
        ("0.5:0.5:3", "empty range"),
        ("0.5:1", "START:STOP:N"),
        ("a:1:2", "numbers"),
        ("0.5:1:1", "N = 1"),
    ],
)
def test_ranges_are_checked(text, message):
    with pytest.raises(sw.SweepError, match=message):
        sw.linspace_axis(text, "--stiffness-scale")
    np.testing.assert_array_equal(sw.linspace_axis("0.25:1:4"), [0.25, 0.5, 0.75, 1.0])


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--stiffness-scale", "1:0.5:3"], "reversed"),
        (["--damping-scale", "0:1:0"], "N = 0"),
        (["--param", "k_q_CD=1:2:2"], "unknown parameter 'k_q_CD'"),
        (["--param", "k_b_CD"], "NAME=START:STOP:N"),
        (["--condition", "upright"], "invalid choice|unknown condition"),
        (["--param", "d_AB=0:0.1:3"], "d_AB.*must be positive"),
        (["--param", "r_GH=0.05837:0.05837:1", "--param", "alpha_GH=0.2:0.2:1"], "unit GH"),
        ([], "nothing to sweep"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(capsys, monkeypatch, argv, message):
    monkeypatch.setattr(
        sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("compiled a bad sweep")
    )
    assert main(["sweep", *argv, "--json"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and re.search(message, lines[0]), captured.err


def test_cli_json_and_output_file(capsys, tmp_path):
    out = tmp_path / "levels.csv"
    argv = [
        "sweep",
        "--stiffness-scale",
        "0.25:1:4",
        "--duration",
        "20",
        "--alpha0",
        "2e-4",
        "--perturbation",
        "thesis",
        "--seed",
        "7",
        "--chunk-size",
        "2",
        "--out",
        str(out),
        "--json",
    ]
    assert main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["n_points"] == 4 and result["failed_points"] == 0
    assert result["coords"] == {"stiffness_scale": [0.25, 0.5, 0.75, 1.0]}
    reference = stiffness_sweep()
    for point in result["points"]:
        ref = reference.sel(stiffness_scale=point["stiffness_scale"])
        for name in ("rms_sway_rad", "peak_internal_torque_Nm", "decay_rate_per_s"):
            assert point[name] == pytest.approx(float(ref[name]), rel=1e-12), name
        assert point["stable"] is bool(ref.stable)
    _assert_same(sw.load(out).sel(stiffness_scale=STIFFNESS_LEVELS), reference, rtol=0, atol=0)
    assert main(argv) == 2  # refuses to overwrite the finished file
    assert capsys.readouterr().err.splitlines() == [
        f"stance sweep: error: output {out} exists; pass --overwrite to replace it"
    ]


def test_the_first_point_in_grid_order_with_an_impossible_geometry_is_named():
    # d_GH = r_GH: a zero length where alpha_GH is within the swept angles (0.2 and 0.1, not 0.96)
    with pytest.raises(
        P.ParameterError,
        match=re.escape(
            "sweep point {'r_GH': 0.05837, 'alpha_GH': 0.2}: unit GH (d=0.05837 m, r=0.05837 m, "
            "alpha=0.2 rad) has no real positive length"
        ),
    ):
        sw.validate_axes({"r_GH": [0.05837], "alpha_GH": [0.96, 0.2, 0.1]})


def test_cli_refuses_an_existing_out_before_any_work_with_one_line(capsys, monkeypatch, tmp_path):
    monkeypatch.setattr(
        sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("swept onto a file")
    )
    out = tmp_path / "done.nc"
    out.write_text("a finished sweep")
    assert main(["sweep", "--stiffness-scale", "1:1:1", "--duration", "1", "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.splitlines() == [
        f"stance sweep: error: output {out} exists; pass --overwrite to replace it"
    ]
    assert [p.name for p in tmp_path.iterdir()] == ["done.nc"]
    assert out.read_text() == "a finished sweep"
    message = f"output {out} exists; pass overwrite=True to replace it"
    with pytest.raises(sw.SweepError, match=re.escape(message)):
        sw.sweep({"stiffness_scale": [1.0]}, duration=1.0, path=out)


def test_a_grid_too_large_to_hold_is_bad_input_with_its_estimate(capsys, monkeypatch):
    monkeypatch.setenv("STANCE_JAX_MEMORY_LIMIT", "1e9")
    monkeypatch.setattr(sw.evaluate, "_evaluate_chunk", lambda *a, **k: pytest.fail("compiled it"))
    span = np.linspace(0.5, 1, 100000)
    axes = {"stiffness_scale": span, "damping_scale": span}
    with pytest.raises(
        MemoryLimitError,
        match=re.escape(
            "a sweep of 10,000,000,000 points needs about 10 TB, more than the limit of 1 GB "
            "(STANCE_JAX_MEMORY_LIMIT)"
        ),
    ):
        sw.sweep(axes)
    argv = ["sweep", "--stiffness-scale", "0.5:1:100000", "--damping-scale", "0.5:1:100000"]
    assert main(argv) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and captured.err.splitlines() == [
        "stance sweep: error: stance sweep of 10,000,000,000 points needs about 46 TB, more than "
        "the limit of 1 GB (STANCE_JAX_MEMORY_LIMIT)"
    ]


def test_a_fall_criterion_changes_which_points_fell_and_the_default_is_the_base_of_support(thesis):
    """About 1 min (two compilations): 10 % stiffness falls forward by either criterion; the full
    stiffness swings back past 0.003 rad, a fall only by ``AngleLimit(0.02, 0.003)``."""
    axes = {"stiffness_scale": [0.1, 1.0]}
    options = dict(duration=2.0, alpha0=0.01, model=FullModel(), chunk_size=2, progress=False)
    default = sw.sweep(axes, **options)
    assert default.fell.values.tolist() == [True, False] and default.ok.values.all()
    assert default.fall_time_s.values[0] == pytest.approx(1.4307, abs=1e-3)  # past the toe
    assert default.attrs["fallen_points"] == 1
    assert sw.metadata(default)["falls"] == BaseOfSupport().describe(thesis)
    limited = sw.sweep(axes, **options, falls=AngleLimit(0.02, 0.003))
    assert limited.fell.values.tolist() == [True, True] and limited.attrs["fallen_points"] == 2
    np.testing.assert_allclose(limited.fall_time_s.values, [0.5575, 0.2891], atol=1e-3)
    assert sw.metadata(limited)["falls"] == {
        "kind": "angle_limit",
        "forward_limit_rad": 0.02,
        "backward_limit_rad": 0.003,
    }
