"""Elasticities d ln metric / d ln parameter: against finite differences, exact scaling identities
(dimensional analysis) and the thesis' facts; report files and the ``stance sensitivity``
command."""

import json

import numpy as np
import pytest

from stance_jax import sensitivity as S
from stance_jax.cli import main
from stance_jax.model import geometry
from stance_jax.model.names import UNITS

DURATION = 4.0
"""Seconds of the simulated experiments in these tests (compile time dominates; keep short)."""


@pytest.fixture(scope="module")
def experiment():
    return S.make_experiment(DURATION)


@pytest.fixture(scope="module")
def result(thesis, experiment):
    return S.sensitivities(thesis, experiment=experiment)


def _sum(result, metric, predicate):
    return sum(e for p, e in result.of(metric).items() if predicate(p))


def is_stiffness(p):
    return p.startswith("k_")


def is_damping(p):
    return p.startswith("c_")


def is_mass(p):
    return p in ("m", "I_zz") or p.startswith("m_")


def is_length(p):
    return p == "h" or p.startswith(("d_", "r_"))


def test_every_metric_and_parameter_is_reported(result):
    assert result.metrics == tuple(S.METRICS) and result.parameters == S.PARAMETERS
    assert len(S.PARAMETERS) == 51 and not result.undefined
    assert np.all(np.isfinite(result.elasticity))


def test_values_match_the_verified_linear_facts(result, thesis):
    # sway pair -0.013727 +- 6.51395i and static stiffness 2489.08 N m/rad (lead's verified facts)
    assert result.value("sway_frequency") == pytest.approx(
        abs(complex(-0.013727, 6.51395)), rel=2e-6
    )
    assert result.value("sway_damping_ratio") == pytest.approx(0.013727 / 6.51395, rel=1e-4)
    assert result.value("static_stiffness") == pytest.approx(2489.08, rel=2e-6)
    # with equilibrium at alpha = 0 the stiffness is s K_el - m g h, so it vanishes at
    # s* = mgh / K_el
    mgh = float(thesis.body.m * thesis.body.g * thesis.body.h)
    k_el = result.value("static_stiffness") + mgh
    assert result.value("critical_stiffness_scale") == pytest.approx(mgh / k_el, rel=1e-9)


def test_zero_valued_parameters_have_zero_elasticity(result):
    for metric in result.metrics:
        for p in ("m_c_CD", "k_c_CD", "c_c_CD"):  # the CD ligament is absent (value 0)
            assert result.of(metric)[p] == 0.0


def test_linear_elasticities_agree_with_finite_differences(thesis, result):
    fd = S.finite_differences(thesis, "linear", step=1e-3)
    for row, metric in zip(fd, S.family_metrics("linear")):
        ad = np.array([result.of(metric)[p] for p in S.PARAMETERS])
        reliable = np.abs(row) > 1e-3 * np.abs(row).max()
        assert reliable.sum() >= 20
        np.testing.assert_allclose(ad[reliable], row[reliable], rtol=1e-4, err_msg=metric)
        np.testing.assert_allclose(
            ad[~reliable], row[~reliable], atol=2e-6 * np.abs(row).max(), err_msg=metric
        )


def test_release_elasticities_agree_with_finite_differences(thesis, experiment, result):
    # one parameter of each kind: body, geometry of two units, tendon stiffness and damping,
    # ligament
    names = ("h", "d_CD", "r_AB", "k_a_CD", "c_a_CD", "k_c_EF")
    fd = S.finite_differences(thesis, "release", names, experiment=experiment, step=1e-3)
    checked = 0
    for row, metric in zip(fd, S.family_metrics("release")):
        for name, value in zip(names, row):
            if (
                abs(value) > 1e-3
            ):  # below this the solver's tolerance (rtol 1e-8) limits the differences
                assert result.of(metric)[name] == pytest.approx(value, rel=1e-4), (metric, name)
                checked += 1
    assert checked >= 30


def test_perturbed_elasticities_agree_with_finite_differences(thesis, experiment, result):
    names = ("h", "d_CD")
    fd = S.finite_differences(thesis, "perturbed", names, experiment=experiment, step=1e-3)
    for row, metric in zip(fd, S.family_metrics("perturbed")):
        for name, value in zip(names, row):
            assert abs(value) > 0.1
            assert result.of(metric)[name] == pytest.approx(value, rel=1e-4), (metric, name)


def test_critical_scale_gradient_is_the_implicit_function_gradient(result, thesis):
    # s* = mgh / (K + mgh) with K the static stiffness: the IFT gradient through the bisection must
    # equal the chain rule through K's (finite-difference checked) elasticities, entry by entry.
    mgh = float(thesis.body.m * thesis.body.g * thesis.body.h)
    k = result.value("static_stiffness")
    for p in S.PARAMETERS:
        e_mgh = 1.0 if p in ("m", "h") else 0.0
        expected = e_mgh - (k * result.of("static_stiffness")[p] + mgh * e_mgh) / (k + mgh)
        assert result.of("critical_stiffness_scale")[p] == pytest.approx(expected, abs=1e-7), p


def test_scaling_identities(result, thesis):
    """Exact identities from dimensional analysis (the model equations are invariant under them).

    Mass: all masses, stiffnesses and dampings x lambda leave the dynamics unchanged (gravity m g h
    scales with m).  Time: stiffnesses x lambda^2, dampings x lambda, g x lambda^2 speed time up by
    lambda.  Length: h, d, r x lambda, I_zz x lambda^2, g x lambda leave angles and times unchanged
    and scale torques by lambda^2.  g enters only through g-bar = mgh/2, m also through I-bar, so
    E_g = E_m - (m h^2 / I_zz) E_Izz.
    """
    ratio = float(thesis.body.m * thesis.body.h**2 / thesis.body.I_zz)

    def e_g(metric):
        return result.of(metric)["m"] - ratio * result.of(metric)["I_zz"]

    def mass(metric):
        return _sum(result, metric, lambda p: is_mass(p) or is_stiffness(p) or is_damping(p))

    def time(metric):
        return (
            2 * _sum(result, metric, is_stiffness)
            + _sum(result, metric, is_damping)
            + 2 * e_g(metric)
        )

    def length(metric):
        return _sum(result, metric, is_length) + 2 * result.of(metric)["I_zz"] + e_g(metric)

    expected = {  # metric: (mass, time, length) degrees
        "sway_frequency": (0, 1, 0),
        "sway_damping_ratio": (0, 0, 0),
        "static_stiffness": (1, 2, 2),
        "critical_stiffness_scale": (0, 0, 0),
    }
    for metric, (m, t, ell) in expected.items():
        assert mass(metric) == pytest.approx(m, abs=1e-8), metric
        assert time(metric) == pytest.approx(t, abs=1e-8), metric
        assert length(metric) == pytest.approx(ell, abs=1e-8), metric
    # the scaling identity: every stiffness x lambda divides the critical scale by lambda
    assert _sum(result, "critical_stiffness_scale", is_stiffness) == pytest.approx(-1.0, abs=1e-9)
    # through the solver: a mass-scaled model follows the same trajectory with lambda-fold torques;
    # under a fixed perturbation torque it sees the torque / lambda, so its sway (5e-6 rad, linear
    # up to relative terms of order alpha) shrinks by 1/lambda
    for metric in ("rms_sway_free", "peak_sway_free", "fit_objective"):
        assert mass(metric) == pytest.approx(0.0, abs=1e-6), metric
    for unit in UNITS:
        assert mass(f"peak_torque_{unit}") == pytest.approx(1.0, abs=1e-6), unit
    for metric in ("rms_sway_perturbed", "peak_sway_perturbed"):
        assert mass(metric) == pytest.approx(-1.0, abs=3e-5), metric


def test_unit_cd_dominates_the_sway_frequency(result, thesis):
    by_unit = {u: result.group_sum("sway_frequency", unit=u, kind="stiffness") for u in UNITS}
    total = result.group_sum("sway_frequency", kind="stiffness")
    # independently: unit i's share of the elastic ankle stiffness
    # arm_i^2 (k_a k_b / (k_a + k_b) + k_c)
    k = np.asarray(thesis.tissue.stiffness)
    arm = np.asarray(geometry.moment_arms(0.0, thesis.geometry))
    share = arm**2 * (k[:, 0] * k[:, 1] / (k[:, 0] + k[:, 1]) + k[:, 2])
    share = share / share.sum()
    assert share[1] == pytest.approx(0.75, abs=0.02)
    for i, unit in enumerate(UNITS):
        assert by_unit[unit] / total == pytest.approx(share[i], abs=0.01), unit
    assert max(by_unit, key=by_unit.get) == "CD"
    # the largest tissue entry of the sway frequency is a CD stiffness
    tissue = [(p, e) for p, e in result.ranked("sway_frequency") if p[:2] in ("k_", "c_", "m_")]
    assert tissue[0][0].endswith("_CD") and tissue[0][0].startswith("k_")
    assert "unit CD carries" in result.reading()


def test_report_tables_and_figures(result, tmp_path):
    names = S.save_report(result, tmp_path, {"condition": "damped-100"})
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(names)
    doc = json.loads((tmp_path / "sensitivities.json").read_text())
    assert doc["sensitivities"]["sway_frequency"]["k_a_CD"] == result.of("sway_frequency")["k_a_CD"]
    assert doc["condition"] == "damped-100"
    lines = (tmp_path / "sensitivities.csv").read_text().splitlines()
    assert (
        lines[0] == "metric,rank,parameter,group,kind,elasticity"
        and len(lines) == 1 + len(S.METRICS) * 51
    )
    first = lines[1].split(",")
    assert first[:3] == ["sway_frequency", "1", result.ranked("sway_frequency")[0][0]]
    md = (tmp_path / "sensitivities.md").read_text()
    assert "## critical_stiffness_scale" in md and "| 1 | d_CD | CD | d |" in md
    for png in ("sensitivity_bars.png", "sensitivity_heatmap.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_names_are_refused(thesis):
    with pytest.raises(S.SensitivityError, match="unknown metric"):
        S.sensitivities(thesis, ["sway_freq"])
    with pytest.raises(S.SensitivityError, match="unknown parameter"):
        S.sensitivities(thesis, ["sway_frequency"], parameters=("k_z_CD",))
    with pytest.raises(S.SensitivityError, match="increasing time"):
        S.make_experiment(1.0, reference=([0.0, 0.0, 1.0], [0.0, 0.0, 0.0]))


def test_command_line(result, tmp_path, capsys):
    linear = [
        "--metric",
        "sway_frequency",
        "--metric",
        "static_stiffness",
        "--metric",
        "critical_stiffness_scale",
    ]
    assert main(["sensitivity", *linear, "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["sensitivities"]) == {
        "sway_frequency",
        "static_stiffness",
        "critical_stiffness_scale",
    }
    assert set(out["sensitivities"]["sway_frequency"]) == set(S.PARAMETERS)
    expected = result.of("sway_frequency")["d_CD"]
    assert out["sensitivities"]["sway_frequency"]["d_CD"] == pytest.approx(expected, rel=1e-12)
    assert len(out["files"]) == 5 and (tmp_path / "sensitivity_heatmap.png").exists()
    # refuses to overwrite; bad metric name; bad fit report: exit 2, one line on stderr
    assert main(["sensitivity", *linear, "--out", str(tmp_path), "--json"]) == 2
    assert "--overwrite" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["sensitivity", "--metric", "nope"])
    assert exit_info.value.code == 2
    capsys.readouterr()
    (tmp_path / "bad.json").write_text(json.dumps({"estimates": {"stiffness_scale": "half"}}))
    assert main(["sensitivity", *linear, "--from-fit", str(tmp_path / "bad.json")]) == 2
    assert "'stiffness_scale'" in capsys.readouterr().err


def test_command_line_at_a_fitted_parameter_set(result, tmp_path, capsys):
    # the minimal fit-report contract: estimates of fit groups (nuisances ignored), identifiability
    # passed on
    report = {
        "estimates": {"stiffness_scale": 0.5, "damping_scale": 3.0, "alpha0": 0.01},
        "identifiability": [
            {"eigenvalue": 1.0, "direction": {"stiffness_scale": 1.0}, "determined": True}
        ],
    }
    (tmp_path / "fit.json").write_text(json.dumps(report))
    args = [
        "sensitivity",
        "--metric",
        "static_stiffness",
        "--metric",
        "critical_stiffness_scale",
        "--from-fit",
        str(tmp_path / "fit.json"),
        "--json",
    ]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["from_fit"]["ignored_nuisances"] == ["alpha0"]
    assert out["from_fit"]["identifiability"] == report["identifiability"]
    # at half stiffness: K = K_el / 2 - mgh and s* doubles; stiffness elasticities of s* still sum
    # to -1
    mgh = 75 * 9.81 * 0.87
    k_el = result.value("static_stiffness") + mgh
    assert out["metrics"]["static_stiffness"]["value"] == pytest.approx(0.5 * k_el - mgh, rel=1e-9)
    assert out["metrics"]["critical_stiffness_scale"]["value"] == pytest.approx(
        2 * result.value("critical_stiffness_scale"), rel=1e-9
    )
    css = out["sensitivities"]["critical_stiffness_scale"]
    assert sum(v for p, v in css.items() if p.startswith("k_")) == pytest.approx(-1.0, abs=1e-9)
