"""Passive, neural and total stiffness of active fits, and their default prior.

* the passive elastic stiffness equals m g h exactly at the critical stiffness scale (found
  independently by bisection on the eigenvalues) and is linear in the stiffness scale;
* an active fit of a synthetic closed loop gives ``stiffness_scale`` the documented default prior,
  reports total = passive + K_p with the delta-method standard error written out here, and recovers
  the true total;
* ``--prior`` parses NAME=MEAN:SD and NAME=none and refuses anything else with exit status 2.
"""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from fit import ControlGain, Nuisance, Scale, fit_trace
from fit.active import PASSIVE_STIFFNESS_PRIOR_MGH
from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from helpers import ACTIVE_TRUTH as TRUTH
from helpers import linear_trace, pd_controller, stochastic_objective
from stance_jax.analysis.linear import critical_stiffness_scale
from stance_jax.cli import main
from stance_jax.io.trace import Trace
from stance_jax.model.control import DelayedPD


def test_passive_elastic_stiffness_is_mgh_at_the_critical_scale(thesis):
    critical = float(critical_stiffness_scale(thesis))
    mgh = float(gravitational_stiffness(thesis))
    assert float(passive_elastic_stiffness(thesis.scaled(critical, 1.0))) == pytest.approx(
        mgh, rel=1e-6
    )
    unit = float(passive_elastic_stiffness(thesis))
    assert float(passive_elastic_stiffness(thesis.scaled(0.37, 1.0))) == pytest.approx(
        0.37 * unit, rel=1e-9
    )
    assert 3100 < unit < 3160  # 3129 N m/rad at stiffness scale 1: static 2489 plus 2 g-bar


@pytest.mark.slow
def test_active_fit_reports_total_stiffness_with_default_prior(thesis):
    free = [
        Scale("stiffness"),
        ControlGain("stiffness"),
        ControlGain("damping"),
        ControlGain("delay"),
    ]
    with_noise = free + [Nuisance("noise_torque"), Nuisance("measurement_noise")]
    v = jnp.asarray([TRUTH[q.name] for q in with_noise])
    sde = stochastic_objective(with_noise, thesis, pd_controller()).sde(v)
    y = linear_trace(
        sde, TRUTH["noise_torque"], TRUTH["measurement_noise"], 0.2, 900, 3
    )  # 180 s at 5 Hz
    r = fit_trace(
        Trace(np.arange(900) * 0.2, y, "closed loop, white noise"),
        free,
        "stochastic",
        controller=DelayedPD(600.0, 200.0, 0.15),
    )
    assert r.converged, r.message

    unit, mgh = float(passive_elastic_stiffness(thesis)), float(gravitational_stiffness(thesis))
    prior = next(g["prior"] for g in r.groups if g["name"] == "stiffness_scale")
    assert prior == pytest.approx(PASSIVE_STIFFNESS_PRIOR_MGH)  # in m g h: fit.active.PassivePrior

    s, kp = r.estimates["stiffness_scale"], r.estimates["control_stiffness"]
    d = r.derived
    assert d["passive_elastic"]["value"] == pytest.approx(unit * s, rel=1e-9)
    assert d["total"]["value"] == pytest.approx(unit * s + kp, rel=1e-9)
    i, k = (
        r.free.index("stiffness_scale"),
        r.free.index("control_stiffness"),
    )  # total = unit s + K_p:
    se_s, se_k, rho = (
        r.std_errors["stiffness_scale"],
        r.std_errors["control_stiffness"],
        r.correlation[i][k],
    )
    se_total = math.sqrt((unit * se_s) ** 2 + se_k**2 + 2 * rho * unit * se_s * se_k)
    assert d["total"]["std_error"] == pytest.approx(se_total, rel=1e-6)
    assert d["total"]["per_mgh"] == pytest.approx(d["total"]["value"] / mgh)
    assert (
        d["total"]["std_error"] < 0.2 * d["control"]["std_error"]
    )  # the split is uncertain, the sum is not
    true_total = unit * TRUTH["stiffness_scale"] + TRUTH["control_stiffness"]
    assert abs(d["total"]["value"] - true_total) < 3 * d["total"]["std_error"], (
        d["total"],
        true_total,
    )
    assert "stiffness / m g h: total" in r.summary()


def test_prior_option(capsys):
    from stance_jax.cli._fit_options import prior_spec

    assert prior_spec("stiffness_scale=0.12:0.06") == ("stiffness_scale", (0.12, 0.06))
    assert prior_spec("stiffness_scale=none") == ("stiffness_scale", None)
    for bad in ("stiffness_scale=0.12", "stiffness_scale=a:b", "=1:2"):
        with pytest.raises(SystemExit) as exit_info:
            main(["fit", "missing.csv", "--prior", bad])
        assert exit_info.value.code == 2
        assert "expected NAME=MEAN:SD" in capsys.readouterr().err
