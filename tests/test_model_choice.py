"""Choosing between the full and the quasi-static model in fits and sweeps.

Facts used: the synthetic releases are made by the core simulator (full model) at stiffness 0.7,
damping 4 with seeded noise, so the truth and the noise level are known; the full model is
simulated independently by ``stance_jax.simulate.solve`` and the quasi-static one by
``stance_jax.model.quasistatic.solve``.
"""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fit import (
    FitError,
    FitResult,
    Nuisance,
    ParameterSpace,
    Scale,
    TrajectoryData,
    TrajectoryObjective,
    fit_trace,
)
from fit import trajectory as tr
from stance_jax import sweep as sw
from stance_jax.cli import main
from stance_jax.io.trace import Trace
from stance_jax.model import Auto, FullModel, QuasiStaticModel
from stance_jax.model.inputs import TabulatedTorque
from stance_jax.model.perturbation import ThesisPerturbation, thesis_perturbation
from stance_jax.simulate import sample_times, simulate, solve

TRUE = {"stiffness_scale": 0.7, "damping_scale": 4.0}
START = {"stiffness_scale": 0.91, "damping_scale": 2.8}
FREE = [Scale("stiffness"), Scale("damping")]
NAMES = ["stiffness_scale", "damping_scale"]
GRID = {"stiffness_scale": [0.5, 1.0], "damping_scale": [1.0, 4.0]}
SWEEP = {
    "duration": 5.0,
    "alpha0": 0.01,
    "perturbation": ThesisPerturbation(),
    "seed": 7,
    "progress": False,
}


def _release(thesis, noise, torque=None, duration=6.0):
    kwargs = {} if torque is None else {"torque": torque}
    sol = simulate(
        thesis.scaled(TRUE["stiffness_scale"], TRUE["damping_scale"]), 0.01, duration, **kwargs
    )
    y = np.asarray(sol.alpha) + np.random.default_rng(6).normal(0.0, noise, len(sol.t))
    return Trace(np.asarray(sol.t), y, f"release, noise {noise:g} rad")


@pytest.fixture(scope="module")
def release(thesis):
    return _release(thesis, 1e-5)


@pytest.fixture(scope="module")
def fits(release):
    models = {"quasistatic": QuasiStaticModel(), "full": FullModel(), "auto": Auto()}
    return {
        m: fit_trace(release, FREE, start=START, model=model).check() for m, model in models.items()
    }


# ----------------------------------------------------------------------------------- fits


def test_quasistatic_fit_equals_the_full_fit_within_a_small_fraction_of_a_standard_error(fits):
    q, f = fits["quasistatic"], fits["full"]
    for name in NAMES + ["alpha0"]:
        assert abs(q.estimates[name] - f.estimates[name]) < 0.05 * f.std_errors[name], (
            name
        )  # measured <= 0.02
        assert q.std_errors[name] == pytest.approx(f.std_errors[name], rel=1e-3)
    for name, value in TRUE.items():
        assert abs(q.estimates[name] - value) < 3 * q.std_errors[name]
    assert q.goodness["residual_sd_rad"] == pytest.approx(1e-5, rel=0.1)  # the added noise
    assert q.options["model"]["used"] == "quasistatic" and q.options["solver"]["name"] == "tsit5"
    assert f.options["model"] == {
        "requested": "full",
        "used": "full",
        "check_max_abs_diff_rad": None,
        "residual_sd_rad": f.goodness["residual_sd_rad"],
        "threshold_rad": None,
        "reason": "full model requested",
    }
    # "auto" keeps the quasi-static fit: same numbers
    assert (
        fits["auto"].estimates == q.estimates
        and fits["auto"].options["model"]["used"] == "quasistatic"
    )


def test_recorded_check_is_the_full_model_at_the_estimate(fits, release, thesis):
    q = fits["quasistatic"]
    check = q.options["model"]
    e = q.estimates
    params = thesis.scaled(e["stiffness_scale"], e["damping_scale"])
    t = jnp.asarray(release.time_s)
    full = solve(
        FullModel(), params, FullModel().initial_state(e["alpha0"], params), t
    )  # independent full solve
    independent = float(np.max(np.abs(np.asarray(full.alpha) - np.asarray(q.curves["model_rad"]))))
    assert check["check_max_abs_diff_rad"] == pytest.approx(independent, rel=0.1)
    assert 1e-9 < check["check_max_abs_diff_rad"] < 1e-7  # measured 2.4e-8 rad
    assert check["residual_sd_rad"] == q.goodness["residual_sd_rad"]
    assert check["threshold_rad"] == pytest.approx(0.1 * check["residual_sd_rad"])
    assert "<= 0.1 x residual SD" in check["reason"]


def test_auto_refits_with_the_full_model_when_the_check_fails(thesis):
    # With 1e-8 rad noise the quasi-static model's 2e-8 rad error is not negligible: it biases
    # the estimates by many standard errors, and "auto" must notice and refit.
    trace = _release(thesis, 1e-8)
    r = fit_trace(trace, FREE, start=START).check()
    model = r.options["model"]
    assert (
        model["requested"] == "auto"
        and model["used"] == "full"
        and r.options["solver"]["name"] == "rodas5"
    )
    assert (
        model["check_max_abs_diff_rad"]
        > model["threshold_rad"]
        == pytest.approx(0.1 * model["residual_sd_rad"])
    )
    assert "refitted with the full model from the quasi-static estimate" in model["reason"]
    biased = model["quasistatic_fit"]
    assert (
        abs(biased["estimates"]["stiffness_scale"] - 0.7)
        > 5 * biased["std_errors"]["stiffness_scale"]
    )
    for name, value in TRUE.items():
        assert abs(r.estimates[name] - value) < 3 * r.std_errors[name], name
    assert r.goodness["residual_sd_rad"] == pytest.approx(1e-8, rel=0.1)
    assert "model: full (full-model check" in r.summary()
    # an explicit quasi-static fit keeps its estimates and warns
    with pytest.warns(UserWarning, match="quasi-static model requested, estimates kept"):
        kept = fit_trace(trace, FREE, start=START, model=QuasiStaticModel())
    assert kept.estimates == biased["estimates"] and kept.options["model"]["used"] == "quasistatic"


def test_report_with_the_model_choice_round_trips(fits, tmp_path):
    path = tmp_path / "fit.json"
    fits["quasistatic"].save(path)
    back = FitResult.load(path)
    assert back.options["model"] == fits["quasistatic"].options["model"]
    assert back.estimates == fits["quasistatic"].estimates
    assert "model: quasistatic (full-model check" in back.summary()


def test_multiple_shooting_with_a_known_torque_on_the_quasistatic_model(thesis):
    times = np.linspace(0.0, 6.0, 61)
    torque = TabulatedTorque(jnp.asarray(times), jnp.asarray(0.5 * np.sin(2 * np.pi * 0.4 * times)))
    trace = _release(thesis, 1e-5, torque)
    r = fit_trace(
        trace, FREE, start=START, torque=torque, segments=2, model=QuasiStaticModel()
    ).check()
    for name, value in TRUE.items():
        assert abs(r.estimates[name] - value) < 3 * r.std_errors[name], name
    model = r.options["model"]
    # measured 1.6e-7 rad: the torque's kinks every 0.1 s cost both adaptive solvers accuracy
    assert (
        model["used"] == "quasistatic" and model["check_max_abs_diff_rad"] < model["threshold_rad"]
    )
    assert r.goodness["rmse_rad"] == pytest.approx(1e-5, rel=0.1)


def test_quasistatic_objective_jacobian_matches_finite_differences(release, thesis):
    objective = TrajectoryObjective(
        ParameterSpace(FREE + [Nuisance("alpha0")]),
        thesis,
        TrajectoryData(
            jnp.asarray(release.time_s),
            jnp.asarray(release.angle_rad),
            jnp.ones(len(release.time_s)),
            jnp.asarray(2.0),
        ),
        QuasiStaticModel(),
        tr.QUASISTATIC_FIT_SETTINGS,
    )
    u = jnp.array([np.log(0.75), np.log(3.6), 0.0101])
    lin = objective.linearise(u)
    J, ok = lin.jacobian, lin.ok
    assert bool(ok)
    for i, h in enumerate([1e-3, 1e-3, 1e-4]):
        e = jnp.zeros(3).at[i].set(h)
        fd = (objective.linearise(u + e).residuals - objective.linearise(u - e).residuals) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd, atol=1e-3 * float(jnp.max(jnp.abs(J[:, i]))))


def test_bad_model_values_are_refused(release):
    with pytest.raises(FitError, match="model 'reduced'; expected one of auto, full, quasistatic"):
        fit_trace(release, FREE, model="reduced")
    with pytest.raises(FitError, match="model 'full' applies to trajectory fits"):
        fit_trace(release, FREE, objective="stochastic", model=FullModel())
    with pytest.raises(
        sw.SweepError,
        match=r"model 'reduced'; expected Auto\(\), FullModel\(\) or QuasiStaticModel\(\)",
    ):
        sw.sweep(GRID, model="reduced", **SWEEP)


# --------------------------------------------------------------------------------- sweeps


@pytest.fixture(scope="module")
def sweeps():
    return {m.name: sw.sweep(GRID, model=m, **SWEEP) for m in (QuasiStaticModel(), FullModel())}


def test_quasistatic_sweep_metrics_match_the_full_sweep(sweeps):
    q, f = sweeps["quasistatic"], sweeps["full"]
    assert q.attrs["model"] == "quasistatic" and f.attrs["model"] == "full"
    # measured: 4e-7 relative (RMS), 6e-6 (peak torque), 3e-7 (frequency), 4e-7 1/s (decay)
    np.testing.assert_allclose(q.rms_sway_rad, f.rms_sway_rad, rtol=1e-5)
    np.testing.assert_allclose(
        q.mean_sway_velocity_rad_per_s, f.mean_sway_velocity_rad_per_s, rtol=1e-5
    )
    np.testing.assert_allclose(q.dominant_frequency_hz, f.dominant_frequency_hz, rtol=1e-5)
    np.testing.assert_allclose(q.decay_rate_per_s, f.decay_rate_per_s, atol=1e-5)
    np.testing.assert_allclose(
        q.peak_internal_torque_Nm, f.peak_internal_torque_Nm, atol=1e-3
    )  # N m
    np.testing.assert_allclose(q.peak_unit_torque_Nm, f.peak_unit_torque_Nm, atol=1e-3)
    for name in ("sway_frequency_hz", "max_real_eigenvalue_per_s", "static_stiffness_Nm_per_rad"):
        np.testing.assert_array_equal(q[name], f[name])  # the linearisation stays full
    assert bool(q.ok.all()) and sw.metadata(q)["solver"]["name"] == "tsit5"
    assert (
        sw.metadata(f)["solver"]["name"] == "exprk4"
        and "model_check_max_abs_diff_rad" not in f.attrs
    )


def test_quasistatic_sweep_records_an_independent_check(sweeps, thesis):
    check = sw.metadata(sweeps["quasistatic"])["model_check"]
    corners = [
        {"stiffness_scale": s, "damping_scale": d}
        for s, d in [(0.5, 1.0), (1.0, 4.0), (0.5, 4.0), (1.0, 1.0)]
    ]
    assert [{k: p[k] for k in GRID} for p in check["points"]] == corners
    assert check["max_abs_diff_rad"] == max(p["max_abs_diff_rad"] for p in check["points"])
    assert (
        check["max_abs_diff_rad"]
        == sweeps["quasistatic"].attrs["model_check_max_abs_diff_rad"]
        < Auto().tolerance
    )
    # the first point, simulated here by both models one at a time (vmapped and single adaptive
    # solves differ at the full solver's ~1e-9 rad error)
    p = thesis.scaled(0.5, 1.0)
    ts = sample_times(5.0, 100.0)
    u = thesis_perturbation(jax.random.PRNGKey(7), 5.0)
    full = solve(FullModel(), p, FullModel().initial_state(0.01, p), ts, u)
    reduced = solve(QuasiStaticModel(), p, QuasiStaticModel().initial_state(0.01, p), ts, u)
    assert check["points"][0]["max_abs_diff_rad"] == pytest.approx(
        float(jnp.max(jnp.abs(full.alpha - reduced.alpha))), abs=2e-9
    )


def test_auto_threshold_and_fallback(sweeps, monkeypatch):
    assert sw.sweep(GRID, **SWEEP).attrs["model"] == "full"  # 4 points < 256
    auto = sw.sweep(GRID, model=Auto(min_points=4), **SWEEP)
    assert auto.attrs["model"] == "quasistatic"
    np.testing.assert_array_equal(auto.rms_sway_rad, sweeps["quasistatic"].rms_sway_rad)
    fallback = sw.sweep(
        GRID, model=Auto(min_points=4, tolerance=1e-12), **SWEEP
    )  # a check that must fail
    check = sw.metadata(fallback)["model_check"]
    assert fallback.attrs["model"] == "full" and "falling back to the full model" in check["reason"]
    assert check["max_abs_diff_rad"] > 1e-12
    np.testing.assert_array_equal(fallback.rms_sway_rad, sweeps["full"].rms_sway_rad)
    monkeypatch.setattr(sw.model_choice, "QUASISTATIC_CHECK", Auto(tolerance=1e-12))
    with pytest.warns(sw.ModelCheckWarning, match="quasi-static model requested, kept"):
        kept = sw.sweep(GRID, model=QuasiStaticModel(), **SWEEP)
    assert kept.attrs["model"] == "quasistatic"


def test_resume_does_not_mix_models(sweeps, tmp_path):
    path = tmp_path / "grid.nc"
    assert (
        sw.sweep(GRID, model=QuasiStaticModel(), chunk_size=2, path=path, max_chunks=1, **SWEEP)
        is None
    )
    with pytest.raises(sw.SweepError, match="different sweep"):
        sw.sweep(GRID, model=FullModel(), chunk_size=2, path=path, **SWEEP)
    done = sw.sweep(GRID, model=QuasiStaticModel(), chunk_size=2, path=path, **SWEEP)
    np.testing.assert_array_equal(done.rms_sway_rad, sweeps["quasistatic"].rms_sway_rad)
    back = sw.load(path)
    assert back.attrs["model"] == "quasistatic" and sw.metadata(back)["model"] == "quasistatic"
    assert sw.metadata(back)["model_check"] == sw.metadata(sweeps["quasistatic"])["model_check"]


# ------------------------------------------------------------------------------------ CLI


def test_cli_model_round_trip(fits, sweeps, release, tmp_path, capsys):
    csv = tmp_path / "release.csv"
    np.savetxt(
        csv,
        np.column_stack([release.time_s, release.angle_rad]),
        delimiter=",",
        header="time_s,angle_rad",
        comments="",
        fmt="%.17g",
    )
    base = [
        "fit",
        str(csv),
        "--free",
        "stiffness_scale,damping_scale",
        "--start",
        "stiffness_scale=0.91",
        "damping_scale=2.8",
    ]
    assert main(base + ["--model", "quasistatic", "--json", "--out", str(tmp_path / "q")]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["options"]["model"]["used"] == "quasistatic"
    for name in NAMES:
        assert out["estimates"][name] == pytest.approx(
            fits["quasistatic"].estimates[name], rel=1e-9
        )
    assert FitResult.load(tmp_path / "q" / "fit.json").options["model"] == out["options"]["model"]
    assert main(base + ["--model", "full"]) == 0
    text = capsys.readouterr().out
    assert "model: full (full model requested)" in text
    with pytest.raises(SystemExit) as exit_:
        main(base + ["--model", "reduced"])
    assert exit_.value.code == 2
    assert "invalid choice: 'reduced'" in capsys.readouterr().err
    argv = [
        "sweep",
        "--stiffness-scale",
        "0.5:1:2",
        "--damping-scale",
        "1:4:2",
        "--duration",
        "5",
        "--alpha0",
        "0.01",
        "--perturbation",
        "thesis",
        "--seed",
        "7",
        "--json",
    ]
    assert main(argv + ["--model", "quasistatic"]) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    assert result["model"] == sw.metadata(sweeps["quasistatic"])["model_check"]
    assert "model: quasistatic (checked 4 point(s) against the full model" in captured.err
    rms = {(p["stiffness_scale"], p["damping_scale"]): p["rms_sway_rad"] for p in result["points"]}
    assert rms[(0.5, 4.0)] == pytest.approx(
        float(sweeps["quasistatic"].rms_sway_rad.sel(stiffness_scale=0.5, damping_scale=4.0)),
        rel=1e-12,
    )
    assert main(argv) == 0  # auto, 4 points: full
    assert "model: full (4 points < 256: full model)" in capsys.readouterr().err
