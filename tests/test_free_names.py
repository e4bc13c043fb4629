"""The command line's grammar of free quantities (``stance_jax.cli._free_names``).

* each name parses to its value of :mod:`fit.free` (``stiffness_scale_tendon`` is
  ``Scale("stiffness", tissue="tendon")``), bounds to ``LogBounded``/``Bounded`` and priors to
  ``Normal``;
* unknown names, bad bounds and priors are refused with the message that names the quantity;
* a list of names takes bounds and priors by name, ``None`` a :class:`fit.Flat` prior, and the
  nuisances the fit adds where bounds or priors name them.
"""

import pytest

import fit
from stance_jax.cli._free_names import CONTROL_NAMES, parse_free, parse_free_list


def test_names_parse_to_their_values():
    assert parse_free("stiffness_scale") == fit.Scale("stiffness")
    assert parse_free("stiffness_scale_tendon") == fit.Scale("stiffness", tissue="tendon")
    assert parse_free("damping_scale_CD") == fit.Scale("damping", unit_row="CD")
    assert parse_free("control_delay") == fit.ControlGain("delay")
    assert parse_free("noise_corner_hz") == fit.NoiseCorner()
    assert parse_free("k_b_CD") == fit.Parameter("k_b_CD")
    assert parse_free("noise_torque").transform == fit.Log()
    assert parse_free("alpha0").transform == fit.Identity()
    assert CONTROL_NAMES == (
        "control_stiffness",
        "control_damping",
        "control_delay",
        "control_integral",
        "control_proprioceptive_weight",
        "control_visual_weight",
        "noise_corner_hz",
    )
    assert parse_free("control_visual_weight").transform == fit.Bounded(0.0, 1.0)
    bounded = parse_free("stiffness_scale", bounds=(0.1, 10.0), prior=(1.0, 0.5))
    assert bounded == fit.Scale(
        "stiffness", transform=fit.LogBounded(0.1, 10.0), prior=fit.Normal(1.0, 0.5)
    )
    assert bounded == fit.Scale("stiffness").bounded(0.1, 10.0).with_prior(1.0, 0.5)
    assert parse_free("alpha0", bounds=(-0.1, 0.1)).transform == fit.Bounded(-0.1, 0.1)


@pytest.mark.parametrize(
    "bad, match",
    [
        (lambda: parse_free("stiffnes_scale"), "unknown free group 'stiffnes_scale'"),
        (lambda: parse_free("stiffness_scale_bone"), "after stiffness_scale_ expected a tissue"),
        (
            lambda: parse_free("stiffness_scale", bounds=(0.1, float("inf"))),
            r"^bounds of stiffness_scale: \(0\.1, inf\) must be finite$",
        ),
        (
            lambda: parse_free("stiffness_scale", prior=(1.0, float("inf"))),
            r"^prior of stiffness_scale: mean 1\.0 and standard deviation inf must be finite$",
        ),
        (
            lambda: parse_free("damping_scale", bounds=(0.0, 1.0)),
            r"^bounds of damping_scale: lower bound 0\.0 must be positive \(log scale\)$",
        ),
        (
            lambda: parse_free_list(["stiffness_scale"], bounds={"damping_scale": (1.0, 2.0)}),
            "bound or prior given for 'damping_scale', which is not free",
        ),
    ],
)
def test_bad_names_bounds_and_priors_are_refused_by_name(bad, match):
    with pytest.raises(fit.FitError, match=match):
        bad()


def test_a_list_takes_bounds_priors_and_the_nuisances_they_name():
    free = parse_free_list(
        ["stiffness_scale", "control_delay", "stiffness_scale"],
        bounds={"measurement_noise": (1e-6, 1e-3)},
        priors={"stiffness_scale": None},
        implicit=("noise_torque", "measurement_noise"),
    )
    assert free == [
        fit.Scale("stiffness", prior=fit.Flat()),
        fit.ControlGain("delay"),
        fit.Nuisance("noise_torque"),
        fit.Nuisance("measurement_noise").bounded(1e-6, 1e-3),
    ]
