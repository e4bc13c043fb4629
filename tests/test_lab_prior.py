"""The laboratory prior of the measurement noise (benchmarks/real_recordings.py --lab-prior): the
log-normal distribution of the determined estimates, handed to fit.active.LogNormal in its
(mean, sd) of the value, recovers the logs' mean and SD it was built from."""

import importlib.util
import math

import numpy as np

from conftest import ROOT
from fit.active import LogNormal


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
