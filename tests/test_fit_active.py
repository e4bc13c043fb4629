"""Stochastic fits under delayed neural feedback (docs/fitting.md, "Active control").

* the closed-loop likelihood with a passive controller equals today's modal truncation of the
  full model (two independent constructions of the same linear model);
* the Kalman likelihood of the closed loop (Pade delay, low-pass noise state), stable and
  unstable, equals a filter written out here with scipy (``expm``, Van Loan integral by
  quadrature);
* the low-pass noise keeps the white-noise convention of ``sigma_w`` in the limit f_c -> inf;
* synthetic recovery (the full model under ``DelayedPD``, 20 seeds): ``tests/test_recovery.py``;
* the command line's JSON (``--controller pd --compare``) and bad input; old reports still load.
"""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import quad_vec

from fit import (
    ControlGain,
    FitResult,
    NoiseCorner,
    Nuisance,
    ParameterSpace,
    Scale,
    StochasticObjective,
    compare,
    fit_trace,
)
from fit.active import feedback_model
from fit.stochastic import StochasticData
from helpers import ACTIVE_TRUTH as TRUTH
from helpers import linear_trace, pd_controller
from stance_jax.cli import main
from stance_jax.io import write_csv_trace
from stance_jax.io.trace import Trace
from stance_jax.model import QuasiStaticModel
from stance_jax.model.control import ClosedLoop, DelayedPD, Passive

NOISE = [Nuisance("noise_torque"), Nuisance("measurement_noise")]
PASSIVE = [Scale("stiffness"), Scale("damping"), *NOISE]
CONTROL = [ControlGain("stiffness"), ControlGain("damping"), ControlGain("delay")]
ACTIVE = [Scale("stiffness"), *CONTROL, NoiseCorner(), *NOISE]


def _data(y, dt):
    y = np.asarray(y) - np.mean(y)
    return StochasticData(jnp.asarray(y), jnp.asarray(dt), jnp.ones(len(y)))


def _closed_loop(free, controller, thesis, data, noise_corner_hz=None):
    """The stochastic objective of the free quantities ``free`` under ``controller``."""
    model, noise = feedback_model(free, controller, noise_corner_hz)
    return StochasticObjective(ParameterSpace(free), thesis, data, model=model, noise=noise)


@pytest.fixture(scope="module")
def mocap_like(thesis):
    """A passive-model trace of 30 s at 20 Hz (from the full model's modal truncation)."""
    from fit.kalman import LinearSDE
    from fit.stochastic import sway_model

    m = sway_model(thesis.scaled(0.3, 5.0))
    return linear_trace(LinearSDE(m.A, m.B), 2.0, 2e-4, 0.05, 600, 1)


def test_passive_closed_loop_equals_modal_truncation(thesis, mocap_like):
    data = _data(mocap_like, 0.05)
    space = ParameterSpace(PASSIVE)
    passive_loop = ClosedLoop(QuasiStaticModel(), Passive())
    for values in (
        [0.3, 5.0, 2.0, 2e-4],
        [0.19, 1.0, 1.0, 1e-3],
        [1.0, 10.0, 0.5, 1e-4],
    ):  # 0.19: unstable
        u = space.to_internal(dict(zip(space.names, values)))
        modal = float(StochasticObjective(space, thesis, data).value(u))
        quasi = float(StochasticObjective(space, thesis, data, model=passive_loop).value(u))
        # the two differ only by the fast tendon modes' quasi-static share of the output (< 1e-3 of
        # the gain)
        assert abs(quasi - modal) < 1e-6 * abs(modal), (values, modal, quasi)


def _scipy_nll(A, B, noise, meas, dt, y, x0, P0, burn_in=2):
    """The Kalman NLL written out with scipy: Ad = expm(A dt), Qd by quadrature of
    e^{As} B B' e^{A's}."""
    Ad = sla.expm(A * dt)
    Qd = (
        noise**2
        * quad_vec(
            lambda s: sla.expm(A * s) @ B @ B.T @ sla.expm(A.T * s),
            0.0,
            dt,
            epsabs=1e-14,
            epsrel=1e-11,
        )[0]
    )
    x, P, total = x0.copy(), P0.copy(), 0.0
    for k, yk in enumerate(y):
        S = P[0, 0] + meas**2
        e = yk - x[0]
        if k >= burn_in:
            total += 0.5 * (math.log(2 * math.pi * S) + e**2 / S)
        K = P[:, 0] / S
        x = Ad @ (x + K * e)
        P = P - np.outer(K, P[0])
        P = Ad @ P @ Ad.T + Qd
    return total


@pytest.mark.parametrize("kp, label", [(400.0, "stable"), (60.0, "unstable")])
def test_closed_loop_likelihood_against_scipy_filter(thesis, mocap_like, kp, label):
    data = _data(mocap_like[:200], 0.05)
    space = ParameterSpace(ACTIVE)
    objective = _closed_loop(ACTIVE, DelayedPD(kp, 250.0, 0.15), thesis, data)
    values = TRUTH | {"control_stiffness": kp}
    v = jnp.asarray([values[n] for n in space.names])
    sde = objective.sde(v)
    eig = np.linalg.eigvals(np.asarray(sde.A))
    assert (eig.real.max() > 0) == (label == "unstable")
    assert sde.A.shape == (2 + 4 + 1, 2 + 4 + 1)  # sway, 4 Pade states, noise filter
    ours = float(objective.value(space.to_internal(values)))
    # the filter's start, rebuilt: broad prior on the sway, controller held (a long hold: the Pade
    # states' steady state, -A^-1 B times the sway signal), noise state stationary
    from stance_jax.model.control import pade_realisation

    A_pade, B_pade, _, _ = (np.asarray(x) for x in pade_realisation(0.15, 4))
    held = -np.linalg.solve(A_pade, B_pade[:, 0])
    T = np.zeros((7, 2))
    T[:2, :2] = np.eye(2)
    T[2:6, 0], T[2:6, 1] = kp * held, 250.0 * held
    y = np.asarray(data.y)
    P0 = T @ (100 * np.diag([np.var(y), np.var(np.diff(y)) / 0.05**2 + np.var(y) / 0.05**2])) @ T.T
    P0[6, 6] = values["noise_torque"] ** 2 * 2 * np.pi * 0.5 / 2
    theirs = _scipy_nll(
        np.asarray(sde.A),
        np.asarray(sde.B),
        values["noise_torque"],
        values["measurement_noise"],
        0.05,
        y,
        T @ np.array([y[0], 0.0]),
        P0,
    )
    assert abs(ours - theirs) < 1e-7 * abs(theirs), (ours, theirs)


def test_lowpass_noise_keeps_white_noise_convention(thesis, mocap_like):
    data = _data(mocap_like, 0.05)
    free = ACTIVE[:4] + NOISE
    space = ParameterSpace(free)
    u = space.to_internal({n: TRUTH[n] for n in space.names})
    objectives = {"white": _closed_loop(free, pd_controller(), thesis, data)} | {
        fc: _closed_loop(free, pd_controller(), thesis, data, noise_corner_hz=fc)
        for fc in (0.5, 5.0, 20.0)
    }
    value = {k: float(o.value(u)) for k, o in objectives.items()}
    gap = {fc: abs(value[fc] - value["white"]) for fc in (0.5, 5.0, 20.0)}
    assert gap[0.5] > 100  # a corner inside the sway band changes the likelihood
    assert (
        gap[20.0] < gap[5.0] / 8 < gap[0.5] / 8
    )  # and it converges to the white noise as f_c^-2 (16x)


def test_aic_bic_and_compare(thesis, mocap_like):
    trace = Trace(np.arange(len(mocap_like)) * 0.05, mocap_like, "passive synthetic")
    passive = fit_trace(trace, [Scale("stiffness")], "stochastic", sample_rate=None)
    k, n = 3, len(mocap_like) - 2
    assert passive.aic == pytest.approx(2 * k - 2 * passive.log_likelihood, rel=1e-12)
    assert passive.bic == pytest.approx(k * math.log(n) - 2 * passive.log_likelihood, rel=1e-12)
    space = ParameterSpace([Scale("stiffness"), *NOISE])
    assert list(space.names) == passive.free
    u = space.to_internal(passive.estimates)
    nll = float(StochasticObjective(space, thesis, _data(mocap_like, 0.05)).value(u))
    assert passive.log_likelihood == pytest.approx(-nll, rel=1e-9)
    with pytest.raises(ValueError, match="different samples"):
        other = fit_trace(trace, [Scale("stiffness")], "stochastic", sample_rate=10.0)
        compare(passive, other)


def test_old_reports_still_load(tmp_path, mocap_like):
    trace = Trace(np.arange(len(mocap_like)) * 0.05, mocap_like, "passive synthetic")
    result = fit_trace(trace, [Scale("stiffness")], "stochastic")
    document = json.loads(result.to_json())
    for key in ("log_likelihood", "aic", "bic", "comparison"):
        document.pop(key)
    path = tmp_path / "old.json"
    path.write_text(json.dumps(document))
    old = FitResult.load(path)
    assert old.log_likelihood is None and old.comparison is None
    assert old.estimates == result.estimates
    result.save(tmp_path / "new.json")
    assert FitResult.load(tmp_path / "new.json").aic == pytest.approx(result.aic, rel=1e-15)


def test_cli_bad_controller_input(tmp_path, mocap_like, capsys):
    path = write_csv_trace(
        Trace(np.arange(len(mocap_like)) * 0.05, mocap_like, "x"), tmp_path / "x.csv"
    )
    for argv in (
        ["--controller", "pd", "--control-delay", "-0.1"],
        ["--controller", "lqr"],
        ["--controller", "pd", "--control-stiffness", "nan"],
    ):
        try:
            code = main(["fit", str(path), "--objective", "stochastic", *argv, "--json"])
        except SystemExit as exit_:
            code = exit_.code
        assert code == 2, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(("delay" in e or "lqr" in e or "stiffness" in e) for e in err), err


# --------------------------------------------------------------- the slow ones: fits under feedback


@pytest.fixture(scope="module")
def active_trace(thesis):
    """A stable closed loop sampled exactly (linear, fast): 120 s at 20 Hz."""
    objective = _closed_loop(ACTIVE, pd_controller(), thesis, _data(np.zeros(20), 0.05))
    v = jnp.asarray([TRUTH[q.name] for q in ACTIVE])
    sde = objective.sde(v)
    y = linear_trace(sde, TRUTH["noise_torque"], TRUTH["measurement_noise"], 0.05, 2400, 7)
    return Trace(np.arange(2400) * 0.05, y, "closed-loop synthetic")


@pytest.mark.slow
def test_cli_active_fit_json(tmp_path, active_trace, capsys):
    path = write_csv_trace(active_trace, tmp_path / "active.csv")
    free = "stiffness_scale,control_stiffness,control_damping,control_delay"
    code = main(
        [
            "fit",
            str(path),
            "--objective",
            "stochastic",
            "--controller",
            "pd",
            "--free",
            free,
            "--compare",
            "--json",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    assert code in (0, 1)
    assert code == (0 if out["converged"] else 1)
    names = free.split(",")
    assert set(names) <= set(out["estimates"]) and set(names) <= set(out["std_errors"])
    for key in ("converged", "log_likelihood", "aic", "bic"):
        assert key in out
    assert "spectrum_log10_rms_ratio_below_1Hz" in out["goodness"]
    for side in ("passive", "active"):
        assert set(out["comparison"][side]) >= {
            "log_likelihood",
            "aic",
            "bic",
            "spectrum_log10_rms_ratio_below_1Hz",
        }
    assert out["aic"] == pytest.approx(2 * 6 - 2 * out["log_likelihood"])
    assert (
        out["comparison"]["active"]["aic"] < out["comparison"]["passive"]["aic"]
    )  # the truth is active
    assert out["options"]["likelihood_sample_rate_Hz"] == pytest.approx(5.0)
    assert out["goodness"]["upright_stable"] is True


@pytest.mark.slow
def test_real_forceplate_active_beats_passive_and_measurement_noise_is_interior(shared_data):
    """At the active fits' 5 Hz, with low-pass torque noise, the measurement noise of a force-plate
    trial is determined (estimate > 2 standard errors), where the passive 100 Hz fit drives it to
    its bound."""
    from stance_jax.io import read_trace

    trace = read_trace(shared_data / "forceplate" / "control_1_trial_0.tsv", "forceplate")
    free = [Scale("stiffness"), *CONTROL, NoiseCorner()]
    r = fit_trace(trace, free, "stochastic", controller=DelayedPD(600.0, 200.0, 0.15), compare=True)
    assert r.options["likelihood_sample_rate_Hz"] == pytest.approx(5.0)
    assert r.estimates["measurement_noise"] > 2 * r.std_errors["measurement_noise"]
    assert r.comparison["delta_aic"] < -20
    assert (
        r.goodness["spectrum_log10_rms_ratio_below_1Hz"]
        < 0.5 * r.comparison["passive"]["spectrum_log10_rms_ratio_below_1Hz"]
    )
