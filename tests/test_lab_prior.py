"""The laboratory prior of the measurement noise (benchmarks/real_recordings.py --lab-prior): the
log-normal distribution of the determined estimates, handed to fit.LogNormal in its (mean, sd) of
the value, recovers the logs' mean and SD it was built from; the command line's
``--prior NAME=lognormal:MEAN:SD`` gives it to a single trial's fit."""

import importlib.util
import json
import math

import numpy as np
import pytest

from conftest import ROOT
from fit import LogNormal, Normal
from stance_jax.cli import main


def _real_recordings():
    spec = importlib.util.spec_from_file_location(
        "real_recordings", ROOT / "benchmarks" / "real_recordings.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_lab_prior_is_the_log_normal_of_the_determined_estimates():
    rng = np.random.default_rng(0)
    mu, s = math.log(2e-4), 0.55
    values = np.exp(mu + s * rng.standard_normal(400))
    rows = [
        {"trial": f"control_{k}_trial_0", "measurement_noise": v, "measurement_noise_se": 1e-5}
        | {"at_bound": []}
        for k, v in enumerate(values)
    ]
    rows += [  # not determined, and the motion-capture trial: all left out
        {"trial": "control_98_trial_0", "measurement_noise": 1e-12, "measurement_noise_se": np.inf}
        | {"at_bound": ["measurement_noise"]},
        {"trial": "control_99_trial_0", "measurement_noise": 1e-9, "measurement_noise_se": np.inf}
        | {"at_bound": []},
        {"trial": "bmc_posture", "measurement_noise": 1.0, "measurement_noise_se": 1.0}
        | {"at_bound": []},
    ]
    prior = _real_recordings().lab_prior(rows)
    assert prior["trials"] == 400
    np.testing.assert_allclose(prior["geometric_mean_rad"], np.exp(np.mean(np.log(values))))
    np.testing.assert_allclose(prior["log_sd"], np.std(np.log(values), ddof=1))
    assert abs(math.log(prior["geometric_mean_rad"]) - mu) < 3 * s / 20  # 3 SE of 400 draws
    assert abs(prior["log_sd"] / s - 1) < 3 / math.sqrt(2 * 400)
    density = LogNormal(prior["mean_rad"], prior["sd_rad"])
    np.testing.assert_allclose(density.log_sd, prior["log_sd"], rtol=1e-12)
    at = prior["geometric_mean_rad"] * np.exp(np.array([0.0, prior["log_sd"]]))
    np.testing.assert_allclose(density.log_density(at), [0.0, -0.5], atol=1e-12)


def test_a_log_normal_prior_on_the_command_line(capsys):
    from stance_jax.cli._fit_options import prior_spec
    from stance_jax.cli._free_names import parse_free

    assert prior_spec("measurement_noise=lognormal:2e-4:1e-4") == (
        "measurement_noise",
        ("lognormal", 2e-4, 1e-4),
    )
    quantity = parse_free("measurement_noise", prior=("lognormal", 2e-4, 1e-4))
    assert type(quantity.prior) is LogNormal and quantity.prior.mean == 2e-4
    assert type(parse_free("measurement_noise", prior=(2e-4, 1e-4)).prior) is Normal
    for bad, message in (
        ("measurement_noise=lognormal:-1e-4:1e-4", "needs a positive MEAN"),
        ("measurement_noise=lognormal:2e-4", "NAME=lognormal:MEAN:SD"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            main(["fit", "missing.csv", "--prior", bad])
        assert exit_info.value.code == 2 and message in capsys.readouterr().err


@pytest.mark.slow
def test_the_laboratory_prior_determines_a_trials_measurement_noise(shared_data, capsys):
    """control_6_trial_2 alone runs its measurement noise to zero (9e-9 rad, benchmarks/
    real_recordings.json); under the laboratory's log-normal it is interior, below the prior's
    geometric mean of 1.95e-4 rad (the trial pulls it down) and determined to better than 60 %."""
    code = main(
        [
            "fit",
            str(shared_data / "forceplate" / "control_6_trial_2.tsv"),
            "--format",
            "forceplate",
            "--objective",
            "stochastic",
            "--controller",
            "pd",
            "--free",
            "stiffness_scale,control_stiffness,control_damping,control_delay",
            "--prior",
            "measurement_noise=lognormal:2.28e-4:1.38e-4",
            "--json",
            "--quiet",
        ]
    )
    out = json.loads(capsys.readouterr().out)
    value, se = out["estimates"]["measurement_noise"], out["std_errors"]["measurement_noise"]
    assert code == 0 and out["converged"]
    assert 3e-5 < value < 1.95e-4 and se < 0.6 * value
    (group,) = [g for g in out["groups"] if g["name"] == "measurement_noise"]
    assert group["prior"] == [2.28e-4, 1.38e-4]
