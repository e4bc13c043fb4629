"""Release fits (objective 3a), parameter groups, reports and the ``stance fit`` command.

A synthetic release trace at stiffness scale 0.7 and damping scale 4 with
1e-5 rad noise, fitted from a start 30 % off, recovers stiffness within 1 % and damping within
5 %.  The forward-mode gradient of the objective agrees with finite differences.
"""

import json
import warnings

import jax.numpy as jnp
import numpy as np
import optimistix as optx
import pytest

from fit import (
    FitError,
    FitResult,
    Nuisance,
    Parameter,
    ParameterSpace,
    Scale,
    TrajectoryData,
    TrajectoryObjective,
    fit_trace,
)
from fit import trajectory as tr
from stance_jax.cli import main
from stance_jax.io.trace import Trace
from stance_jax.model import FullModel
from stance_jax.model import params as P
from stance_jax.simulate import simulate

FREE = [Scale("stiffness"), Scale("damping")]
TRUE = {"stiffness_scale": 0.7, "damping_scale": 4.0}
NOISE = 1e-5
DURATION = 6.0
START = {"stiffness_scale": 0.7 * 1.3, "damping_scale": 4.0 * 0.7}  # 30 % off each


@pytest.fixture(scope="module")
def release(thesis):
    """The 6a trace, made with the core simulator (not the fit's own solve) plus seeded noise."""
    sol = simulate(thesis.scaled(TRUE["stiffness_scale"], TRUE["damping_scale"]), 0.01, DURATION)
    noise = np.random.default_rng(6).normal(0.0, NOISE, len(sol.t))
    return Trace(np.asarray(sol.t), np.asarray(sol.alpha) + noise, "synthetic release")


@pytest.fixture(scope="module")
def release_fit(release):
    return fit_trace(release, FREE, "trajectory", start=START)


def test_release_fit_recovers_scales_from_30_percent_off(release_fit):
    r = release_fit.check()
    assert abs(r.estimates["stiffness_scale"] / 0.7 - 1) < 0.01
    assert abs(r.estimates["damping_scale"] / 4.0 - 1) < 0.05
    # the residuals are the added noise: RMSE within 10 % of 1e-5 rad
    assert r.goodness["rmse_rad"] == pytest.approx(NOISE, rel=0.1)
    assert r.goodness["r2"] > 0.9999
    # reported uncertainty is honest: truth within 3 standard errors
    for name, value in TRUE.items():
        assert abs(r.estimates[name] - value) < 3 * r.std_errors[name]
    # the Fisher information has as many determined directions as free groups
    assert all(d["determined"] for d in r.identifiability)
    assert r.newton_decrement < 0.05


def test_same_start_same_result(release, release_fit):
    again = fit_trace(release, FREE, "trajectory", start=dict(START))
    assert again.estimates == release_fit.estimates


def test_iteration_cap_is_reported_not_converged(release):
    r = fit_trace(release, FREE, start={"stiffness_scale": 0.91}, maxiter=1)
    assert not r.converged and "cap" in r.message
    with pytest.raises(RuntimeError, match="did not converge"):
        r.check()


def test_a_batch_on_one_process_computes_no_cross_process_digest(release, monkeypatch):
    """``fit_batch`` hands ``processes.shared`` its inputs' digest as a function, called only when
    several processes compare it."""
    from fit import fit_batch
    from stance_jax import processes

    monkeypatch.setattr(processes, "digest", lambda *a: pytest.fail("a digest on one process"))
    [r] = fit_batch(
        [release],
        FREE,
        "trajectory",
        start={"stiffness_scale": 0.91},
        maxiter=1,
    )
    assert not r.converged and "cap" in r.message
    doubled = processes.shared(lambda xs: [2 * x for x in xs], [1, 2], lambda: pytest.fail("keyed"))
    assert doubled == [2, 4]


def test_objective_gradient_matches_finite_differences(release, thesis):
    """Item 6c for 3a: J (forward mode through diffrax) and the NLL gradient vs central
    differences."""
    objective = TrajectoryObjective(
        ParameterSpace(FREE + [Nuisance("alpha0")]),
        thesis,
        TrajectoryData(
            jnp.asarray(release.time_s),
            jnp.asarray(release.angle_rad),
            jnp.ones(len(release.time_s)),
            jnp.asarray(2.0),
        ),
        FullModel(),
        tr.FIT_SETTINGS,
    )

    def value_info(u):
        lin = objective.linearise(u)
        return lin.value, lin.grad, lin.information, lin.residuals, lin.jacobian, lin.ok

    u = jnp.log(jnp.array([0.75, 3.6]))
    u = jnp.concatenate([u, jnp.array([0.0101])])
    value, grad, info, r, J, ok = value_info(u)
    assert bool(ok)
    # steps large enough that the adaptive solver's ~1e-9 rad jitter (~1e-8 rad) stays well below
    # the tolerance
    for i, h in enumerate([1e-3, 1e-3, 1e-4]):
        e = jnp.zeros(3).at[i].set(h)
        plus, minus = value_info(u + e), value_info(u - e)
        fd_j = (plus[3] - minus[3]) / (2 * h)
        np.testing.assert_allclose(J[:, i], fd_j, atol=1e-3 * float(jnp.max(jnp.abs(J[:, i]))))
        # the NLL is strongly curved: Richardson-extrapolate the central difference (error O(h^4))
        plus2, minus2 = value_info(u + 2 * e), value_info(u - 2 * e)
        fd_g = (8 * (plus[0] - minus[0]) - (plus2[0] - minus2[0])) / (12 * h)
        assert float(grad[i]) == pytest.approx(float(fd_g), rel=2e-3)


def test_groups_apply_and_transform(thesis):
    space = ParameterSpace(
        [
            Scale("stiffness").bounded(0.1, 10.0),
            Scale("stiffness", tissue="tendon"),
            Scale("damping", unit_row="CD").with_prior(1.0, 0.5),
            Parameter("k_b_GH"),
            Parameter("rest_angle_AB"),
        ]
    )
    v = jnp.array([2.0, 3.0, 5.0, 1234.0, 0.01])
    p = space.apply(thesis, v)
    k0, k = np.asarray(thesis.tissue.stiffness), np.asarray(p.tissue.stiffness)
    expected = k0 * 2.0
    expected[:, 0] *= 3.0
    expected[3, 1] = 1234.0
    np.testing.assert_allclose(k, expected)
    c0, c = np.asarray(thesis.tissue.damping), np.asarray(p.tissue.damping)
    expected_c = c0.copy()
    expected_c[1, :] *= 5.0
    np.testing.assert_allclose(c, expected_c)
    assert float(P.get(p, "rest_angle_AB")) == 0.01
    values = {
        "stiffness_scale": 2.0,
        "stiffness_scale_tendon": 3.0,
        "damping_scale_CD": 5.0,
        "k_b_GH": 1234.0,
        "rest_angle_AB": 0.01,
    }
    np.testing.assert_allclose(space.to_values(space.to_internal(values)), v, rtol=1e-12)
    assert float(space.log_prior(v)) == pytest.approx(-0.5 * (4.0 / 0.5) ** 2)
    with pytest.raises(FitError, match="outside its bounds"):
        space.to_internal(values | {"stiffness_scale": 20.0})
    with pytest.raises(FitError, match="must be positive"):
        ParameterSpace([Scale("damping")]).to_internal({"damping_scale": -1.0})


def test_non_finite_starts_bounds_and_priors_are_refused(release):
    inf = float("inf")
    with pytest.raises(FitError, match=r"^stiffness_scale = inf: expected a finite start value$"):
        fit_trace(release, FREE, start={"stiffness_scale": inf})
    with pytest.raises(FitError, match=r"^damping_scale = nan: expected a finite start value$"):
        ParameterSpace([Scale("damping")]).to_internal({"damping_scale": float("nan")})
    with pytest.raises(FitError, match=r"^bounds \(0\.1, inf\) must be finite$"):
        Scale("stiffness").bounded(0.1, inf)
    with pytest.raises(
        FitError, match=r"^prior mean 1\.0 and standard deviation inf must be finite$"
    ):
        Scale("stiffness").with_prior(1.0, inf)


@pytest.mark.parametrize(
    "option, value, message",
    [
        ("--start", "stiffness_scale=inf", "expected a finite VALUE, e.g. stiffness_scale=0.8"),
        ("--start", "damping_scale=nan", "expected a finite VALUE, e.g. stiffness_scale=0.8"),
        (
            "--bounds",
            "stiffness_scale=0.1:inf",
            "expected a finite LO and HI, e.g. measurement_noise=1e-6:1e-3",
        ),
        (
            "--prior",
            "stiffness_scale=-inf:1",
            "expected a finite MEAN and SD, e.g. stiffness_scale=0.12:0.06",
        ),
    ],
)
def test_cli_non_finite_start_bound_or_prior_is_one_line_at_once(capsys, option, value, message):
    with pytest.raises(SystemExit) as exit:
        main(["fit", "data/sample_release.csv", option, value])
    assert exit.value.code == 2
    assert capsys.readouterr().err.splitlines() == [
        f"stance fit: error: argument {option}: {value!r}: {message}"
    ]


def test_standard_errors_of_an_infinite_derivative_give_no_runtime_warning():
    """The RuntimeWarning ``stance fit --start stiffness_scale=inf`` printed after its 60 s: an
    undetermined direction (se = inf) at an estimate whose dv/du is infinite (exp(1000))."""
    from fit.uncertainty import summarise

    space = ParameterSpace([Scale("stiffness")])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = summarise(
            space, np.array([1000.0]), np.zeros((1, 1)), np.zeros(1), 1, ["stiffness_scale"]
        )
    assert out["std_errors"] == {"stiffness_scale": float("inf")}


def test_report_saves_and_reloads(release_fit, tmp_path):
    path = tmp_path / "fit.json"
    release_fit.save(path)
    back = FitResult.load(path)
    assert back.estimates == release_fit.estimates and back.std_errors == release_fit.std_errors
    assert back.converged and back.correlation == release_fit.correlation
    with pytest.raises(FileExistsError):
        release_fit.save(path)
    path.write_text("{}")
    with pytest.raises(ValueError, match="not a fit report"):
        FitResult.load(path)


def test_cli_fit_csv_release(release, tmp_path, capsys):
    csv = tmp_path / "release.csv"
    np.savetxt(
        csv,
        np.column_stack([release.time_s, release.angle_rad]),
        delimiter=",",
        header="time_s,angle_rad",
        comments="",
        fmt="%.12g",
    )
    out = tmp_path / "out"
    rc = main(
        [
            "fit",
            str(csv),
            "--objective",
            "trajectory",
            "--free",
            "stiffness_scale,damping_scale",
            "--json",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    assert result["converged"] is True and result["objective"] == "trajectory"
    assert result["free"][:2] == ["stiffness_scale", "damping_scale"]
    assert abs(result["estimates"]["stiffness_scale"] / 0.7 - 1) < 0.01
    assert abs(result["estimates"]["damping_scale"] / 4.0 - 1) < 0.05
    assert result["rmse_rad"] == pytest.approx(NOISE, rel=0.1)
    assert (
        set(result["std_errors"]) >= {"stiffness_scale", "damping_scale"}
        and result["iterations"] > 0
    )
    assert FitResult.load(out / "fit.json").estimates == result["estimates"]
    assert (out / "fit.png").stat().st_size > 1000
    # a second run refuses to overwrite; bad input exits 2 with one line
    assert main(["fit", str(csv), "--out", str(out)]) == 2
    assert main(["fit", str(csv), "--free", "stiffness_scale,bogus"]) == 2
    assert "unknown free group 'bogus'" in capsys.readouterr().err
    assert main(["fit", str(tmp_path / "missing.csv")]) == 2


def test_lbfgs_reaches_the_same_fit(release, release_fit):
    """optimistix L-BFGS (``method=optx.LBFGS(...)``) agrees with the default Fisher scoring."""
    r = fit_trace(
        release,
        FREE,
        "trajectory",
        start=START,
        method=optx.LBFGS(rtol=1e-8, atol=1e-3),
        maxiter=200,
    ).check()
    for name in TRUE:
        assert abs(r.estimates[name] - release_fit.estimates[name]) < release_fit.std_errors[name]
