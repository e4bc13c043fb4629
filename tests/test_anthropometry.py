"""The subject's body (stance_jax.model.anthropometry): de Leva's and Winter's tables against the
published numbers and each other, the thesis round trip, lever-arm scaling of the passive
stiffness (as the square of the stature ratio), the checks of the inputs."""

import jax
import numpy as np
import pytest

from fit.derived import gravitational_stiffness, passive_elastic_stiffness
from stance_jax.io import forceplate
from stance_jax.model import anthropometry as A
from stance_jax.model.names import ParameterError

SUBJECT = A.SubjectBody(55.0, 1.60)


@pytest.mark.parametrize("sex, total", [("female", 99.99), ("male", 100.00)])
def test_de_leva_mass_fractions_sum_to_the_whole_body(sex, total):
    """Table 4's segment masses (% body mass, arms and legs twice) sum to 100 % (99.99 % women, the
    table's rounding)."""
    k = {"female": 3, "male": 4}[sex]
    assert sum(row[0] * row[k] for row in A.DE_LEVA.values()) == pytest.approx(total, abs=1e-9)


def test_de_leva_mens_lengths_agree_with_winters_fractions():
    """de Leva's male segment lengths / 1741 mm against Winter's (2009, Fig. 4.1) fractions of
    stature: shank 0.285 - 0.039, thigh 0.530 - 0.285, foot 0.152 (within 3 %)."""
    stature = A.DE_LEVA_STATURE_MM["male"]
    for segment, winter in (("shank", 0.285 - 0.039), ("thigh", 0.530 - 0.285), ("foot", 0.152)):
        assert A.DE_LEVA[segment][2] / stature == pytest.approx(winter, rel=0.03), segment


def test_com_fractions_keep_the_readers_mean_and_de_levas_sex_difference():
    """de Leva's segments stacked upright put the CoM at 0.55-0.58 H (published whole-body values:
    56-57 % in men, 55 % in women); the model keeps the readers' 0.55 as the mean of the sexes."""
    female, male = (A.de_leva_com_fraction(s) for s in ("female", "male"))
    assert 0.54 < female < male < 0.58
    assert A.COM_FRACTIONS[None] == forceplate.COM_FRACTION == 0.55
    assert (A.COM_FRACTIONS["female"] + A.COM_FRACTIONS["male"]) / 2 == pytest.approx(0.55)
    assert A.COM_FRACTIONS["male"] / A.COM_FRACTIONS["female"] == pytest.approx(male / female)


def test_the_thesis_subject_gives_back_the_thesis_body(thesis):
    """h = (0.55 - 0.039) H = 0.87 m at H = 1.7025 m: every leaf as the thesis' (1e-12)."""
    height = A.stature_of(0.87)
    assert height == pytest.approx(0.87 / 0.511)
    params = A.subject_params(thesis, A.SubjectBody(75.0, height))
    for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(thesis)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=0)
    assert A.describe(params, "thesis")["mgh_Nm_per_rad"] == pytest.approx(75 * 9.81 * 0.87)


def test_lever_arms_scale_the_passive_stiffness_by_their_square(thesis):
    """A 55 kg, 1.60 m subject: d, r by s = 1.60 / 1.7025, the linearised passive stiffness by s^2
    (3129 -> 2763 N m/rad), m g h = 55 * 9.81 * 0.511 * 1.60, I_zz = 1.89 * (55/75) s^2."""
    s = 1.60 / (0.87 / 0.511)
    params = A.subject_params(thesis, SUBJECT)
    ratio = float(passive_elastic_stiffness(params)) / float(passive_elastic_stiffness(thesis))
    assert ratio == pytest.approx(s**2, rel=1e-9)
    assert float(gravitational_stiffness(params)) == pytest.approx(55 * 9.81 * 0.511 * 1.60)
    assert float(params.body.I_zz) == pytest.approx(1.89 * 55 / 75 * s**2)
    np.testing.assert_allclose(np.asarray(params.geometry.d), np.asarray(thesis.geometry.d) * s)
    assert float(params.friction.lever) == pytest.approx(0.511 * 1.60 + 0.036 * s)
    np.testing.assert_array_equal(params.tissue.stiffness, thesis.tissue.stiffness)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(mass_kg=10.0, height_m=1.7), "mass 10.0 kg"),
        (dict(mass_kg=70.0, height_m=2.6), "height 2.6 m"),
        (dict(mass_kg=70.0, height_m=1.7, sex="other"), "sex 'other'"),
        (dict(mass_kg=70.0, height_m=1.7, com_height_m=0.2), "CoM height 0.2 m"),
    ],
)
def test_impossible_bodies_are_refused_naming_the_value(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        A.SubjectBody(**kwargs)


def test_body_of_a_trace_says_where_it_came_from():
    """Force plates: the mass from the vertical force, the reader's own CoM height; markers: the
    stature from the measured CoM height; an angle table without the mass: no body."""

    class Trace:
        def __init__(self, **metadata):
            self.metadata = metadata

    plates = A.body_of(
        Trace(
            format="forceplate",
            mass_kg=70.3,
            mass_from_force_kg=70.3,
            height_m=1.5,
            height_source="heights_m.tsv",
            com_height_m=0.7665,
        )
    )
    assert (plates.source, plates.com_height) == ("force plates + heights_m.tsv", 0.7665)
    markers = A.body_of(Trace(format="mocap", mass_kg=80.0, height_m=None, com_height_m=0.92))
    assert markers.height_m == pytest.approx(0.92 / 0.511)
    assert markers.source == "given + CoM height from the markers"
    assert A.body_of(Trace(format="csv", mass_kg=None, height_m=1.7)) is None


def test_the_body_proportions_are_the_models_and_the_reader_takes_them_from_it():
    """The model owns the body's fractions and ranges; the force-plate reader imports them (the
    same objects), and importing the model's anthropometry loads neither the reader nor scipy."""
    import subprocess
    import sys

    for name in (
        "COM_FRACTION",
        "ANKLE_FRACTION",
        "MASS_RANGE_KG",
        "HEIGHT_RANGE_M",
        "HEIGHTS_FILE",
    ):
        assert getattr(forceplate, name) is getattr(A, name), name
    assert (A.ANKLE_FRACTION, A.MASS_RANGE_KG, A.HEIGHT_RANGE_M) == (0.039, (15.0, 300), (0.9, 2.5))
    loaded = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, stance_jax.model.anthropometry; "
            "print(sorted(m for m in ('scipy', 'stance_jax.io.forceplate') if m in sys.modules))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert loaded.stdout.split() == ["[]"], loaded.stderr
