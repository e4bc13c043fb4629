"""``stance linearise``: JSON keys and values, figures, refusal to overwrite, bad input; and
notebook 02 run top to bottom."""

import json

import numpy as np
import pytest

from notebooks import run_notebook
from stance_jax.cli import main


@pytest.fixture(scope="module")
def out_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("linearise")


def test_linearise_json_and_figures(out_dir, capsys):
    out = out_dir
    assert main(["linearise", "--json", "--out", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in (
        "eigenvalues",
        "slowest_pair",
        "natural_frequency_hz",
        "damping_ratio",
        "static_stiffness_Nm_per_rad",
        "hankel_singular_values",
        "reduced_tf",
        "critical_stiffness_scale",
        "stable",
        "gain_margin_db",
        "phase_margin_deg",
        "d_poles",
    ):
        assert key in result, key
    assert len(result["eigenvalues"]) == 18
    np.testing.assert_allclose(result["slowest_pair"], [-0.013727, 6.51395], atol=2e-5)
    np.testing.assert_allclose(result["natural_frequency_hz"], 6.51396 / (2 * np.pi), rtol=1e-5)
    np.testing.assert_allclose(result["static_stiffness_Nm_per_rad"], 2489.08, rtol=1e-5)
    np.testing.assert_allclose(result["hankel_singular_values"][:2], [0.0478, 0.0476], atol=1e-4)
    np.testing.assert_allclose(result["reduced_tf"]["den"], [1.0, 0.02745, 42.43], rtol=2e-4)
    np.testing.assert_allclose(result["reduced_tf"]["num"][-1], 0.01705, rtol=2e-4)
    np.testing.assert_allclose(result["critical_stiffness_scale"], 0.2046, atol=1e-4)
    assert result["stable"] is True
    # (3.21) with d(s) poles -1, -1: the same numbers as control.margin (tests/test_linear.py).
    np.testing.assert_allclose(result["gain_margin_db"], 20 * np.log10(1.0139179), atol=1e-5)
    np.testing.assert_allclose(result["phase_margin_deg"], 0.24731, atol=1e-4)
    assert result["d_poles"] == [[-1.0, 0.0], [-1.0, 0.0]]
    # The 18th-order coefficients of (5.4) are printed as a convenience, with their conditioning.
    assert len(result["full_tf"]["den"]) == 19 and result["full_tf"]["den"][0] == 1.0
    assert result["full_tf"]["worst_root_condition"] >= result["full_tf"]["sway_root_condition"] > 0
    for name in ("bode.png", "nyquist.png", "poles.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_linearise_refuses_to_overwrite_and_rejects_bad_input(out_dir, capsys):
    before = (out_dir / "bode.png").stat().st_mtime_ns
    assert main(["linearise", "--out", str(out_dir)]) == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out_dir / "bode.png").stat().st_mtime_ns == before
    assert main(["linearise", "--order", "18"]) == 2
    assert "--order" in capsys.readouterr().err
    assert main(["linearise", "--d-pole", "0.5"]) == 2
    assert "--d-pole" in capsys.readouterr().err


def test_linearise_unstable_stiffness_is_reported_not_reduced(capsys):
    assert main(["linearise", "--json", "--stiffness-scale", "0.2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["stable"] is False
    assert result["slowest_pair"][1] == 0.0 and result["max_real_part"] > 0
    assert result["reduced_tf"] is None and result["hankel_singular_values"] is None
    # The critical scale refers to the parameter file's stiffness, not to the scaled one.
    np.testing.assert_allclose(result["critical_stiffness_scale"], 0.2046, atol=1e-4)
    assert len(result["d_poles"]) == 18


def test_linearise_condition_25_percent(capsys):
    assert main(["linearise", "--json", "--condition", "damped-25"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["stable"] is True
    np.testing.assert_allclose(result["natural_frequency_hz"], 0.248, atol=0.003)
    np.testing.assert_allclose(
        result["static_stiffness_Nm_per_rad"], 0.25 * (2489.08 + 640.1) - 640.1, rtol=1e-3
    )


@pytest.mark.slow
def test_notebook_02_runs():
    run_notebook("02_linear_stability.ipynb")


def test_linearise_closed_loop_against_python_control(thesis, capsys):
    """``--controller pd``: the closed_loop object (keys added only) against python-control's Pade
    loop."""
    import control
    import jax

    from stance_jax.analysis import closed_loop as cl

    mgh = 2 * float(thesis.body.gravity_coefficient)
    kp, kd, tau = 1.3 * mgh, 0.3 * mgh, 0.15
    assert (
        main(
            [
                "linearise",
                "--json",
                "--stiffness-scale",
                "0.15",
                "--controller",
                "pd",
                "--control-stiffness",
                str(kp),
                "--control-damping",
                str(kd),
                "--control-delay",
                str(tau),
            ]
        )
        == 0
    )
    result = json.loads(capsys.readouterr().out)
    assert (
        result["stable"] is False
    )  # the passive keys are unchanged: the 15 % plant alone is unstable
    c = result["closed_loop"]
    assert c["stable"] is True and c["pade_order"] == 4
    np.testing.assert_allclose(
        [c["control_stiffness_mgh"], c["control_damping_mgh_s"]], [1.3, 0.3], rtol=1e-12
    )
    # python-control: plant (alpha, alpha') outputs, control.pade(tau, 4) on K_p alpha + K_d alpha'.
    pl = jax.jit(cl.linear_plant)(thesis.scaled(0.15, 1.0))
    P2 = control.ss(
        np.asarray(pl.A), np.asarray(pl.B), np.stack([pl.alpha_row, pl.rate_row]), np.zeros((2, 1))
    )
    d = control.tf2ss(control.tf(*control.pade(tau, 4)))
    K = control.ss(d.A, d.B @ [[kp, kd]], d.C, d.D @ np.array([[kp, kd]]))
    poles = control.feedback(P2, K, sign=-1).poles()
    slow = sorted(poles, key=abs)[:8]
    np.testing.assert_allclose(
        sorted(np.abs(slow)), sorted(np.hypot(*np.array(c["eigenvalues_slowest"]).T)), rtol=1e-7
    )
    np.testing.assert_allclose(c["max_real_part"], np.max(poles.real), rtol=1e-7)
    # Exact-delay margins: the critical delay is tau + delay margin; static divergence bounds K_p
    # below.
    np.testing.assert_allclose(
        c["critical_delay_s"], tau + c["margins"]["delay_margin_s"], rtol=1e-6
    )
    np.testing.assert_allclose(
        c["critical_control_stiffness_Nm_per_rad"],
        -c["passive_static_stiffness_Nm_per_rad"],
        rtol=1e-6,
    )
    np.testing.assert_allclose(c["critical_control_stiffness_mgh"], 0.2667, atol=1e-3)
    assert set(c["elasticities"]) == {"max_real_part", "natural_frequency_hz", "damping_ratio"}


@pytest.mark.parametrize(
    "extra, match",
    [
        (
            [
                "--controller",
                "pd",
                "--control-stiffness",
                "800",
                "--control-damping",
                "200",
                "--control-delay",
                "-0.1",
            ],
            "delay",
        ),
        (
            [
                "--controller",
                "pd",
                "--control-stiffness",
                "nan",
                "--control-damping",
                "200",
                "--control-delay",
                "0.1",
            ],
            "control-stiffness",
        ),
        (["--controller", "lqr"], "controller"),
        (["--control-stiffness", "800"], "controller pd"),
        (
            [
                "--controller",
                "pd",
                "--control-stiffness",
                "800",
                "--control-damping",
                "200",
                "--control-delay",
                "0.1",
                "--pade-order",
                "0",
            ],
            "pade-order",
        ),
        (
            ["--controller", "pd", "--pade-order", "13"],
            "argument --pade-order: '13' is outside 1..12",
        ),
    ],
)
def test_linearise_controller_bad_input_exits_2(extra, match, capsys):
    try:
        status = main(["linearise", *extra])
    except SystemExit as exit_:  # argparse's own refusals (a non-finite number)
        status = exit_.code
    assert status == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("order, pade_stable", [(4, True), (12, False)])
def test_linearise_long_delay_verdict_is_the_exact_delays(capsys, order, pade_stable):
    """tau = 5 s, far beyond the exact-delay critical delay of 0.143 s, may look stable at a low
    Pade order (order 4: largest real part -0.284 1/s); the verdict is the exact delay's, a
    disagreement a warning."""
    argv = [
        "linearise",
        "--json",
        "--controller",
        "pd",
        "--control-delay",
        "5",
        "--pade-order",
        str(order),
    ]
    assert main(argv) == 0
    captured = capsys.readouterr()
    result = json.loads(captured.out)
    c = result["closed_loop"]
    assert c["stable"] is False and c["unstable_roots_exact"] == 10
    assert c["stable_pade"] is pade_stable
    np.testing.assert_allclose(c["critical_delay_s"], 0.1432, atol=1e-4)
    expected = [
        f"the order-4 Pade closed loop is stable (largest real part "
        f"{c['max_real_part']:.4g} 1/s) but with the exact delay it is unstable (10 roots "
        "in the right half-plane): the verdict is the exact delay's, and a simulation runs "
        "the Pade loop; a higher --pade-order (at most 12) comes closer"
    ]
    assert result["warnings"] == (expected if pade_stable else [])
    assert [line for line in captured.err.splitlines() if "warning" in line] == [
        f"stance linearise: warning: {w}" for w in result["warnings"]
    ]


@pytest.mark.parametrize("integral", [None, 100.0])
def test_exact_unstable_roots_are_those_of_an_accurate_pade_loop(thesis, integral):
    """Where the order-12 Pade delay is accurate (tau <= 1.6 s; the crossovers are at 4.5 and
    9.1 rad/s) its right-half-plane eigenvalues are as many as ``exact_unstable_roots`` counts: 2
    from 0.143 s, 4 from 0.834 s, 2 again from 0.929 s (a pair crossing back), 4 from 1.53 s."""
    import jax

    from stance_jax.analysis import closed_loop as cl
    from stance_jax.model.control import DelayedPD

    plant = jax.jit(cl.linear_plant)(thesis)
    counts = []
    for tau in (0.05, 0.15, 0.5, 0.88, 1.0, 1.6):
        controller = DelayedPD(640.0, 250.0, tau, integral=integral, pade_order=12)
        pade = int(np.sum(np.linalg.eigvals(np.asarray(cl.assemble(plant, controller).A)).real > 0))
        counts.append((float(jax.jit(cl.exact_unstable_roots)(plant, controller)), pade))
    assert counts == [(0, 0), (2, 2), (2, 2), (4, 4), (2, 2), (4, 4)]
