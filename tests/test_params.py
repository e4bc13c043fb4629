"""Parameter pytrees, the bundled thesis file and validation."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from stance_jax.model import params as P
from stance_jax.model.names import split_name


def test_thesis_values_match_table_4_4(thesis):
    # Table 4.4 of the thesis, column by column (independent of Appendix D's sums).
    table = {
        "m_a": (0.054, 0.079, 0.084, 0.086),
        "m_b": (0.129, 0.281, 0.034, 0.026),
        "m_c": (0.004, 0.0, 0.036, 0.035),
        "k_a": (43300, 369710, 43300, 43600),
        "k_b": (460000, 819000, 43300, 43300),
        "k_c": (142000, 0, 197000, 109100),
        "c_a": (48.35, 164.45, 60.31, 61.23),
        "c_b": (243.60, 460.32, 38.37, 33.55),
        "c_c": (23.83, 0, 71.78, 99.76),
    }
    values = thesis.to_dict()
    for stem, row in table.items():
        for unit, expected in zip(P.UNITS, row):
            assert values[f"{stem}_{unit}"] == pytest.approx(expected, rel=1e-12, abs=1e-12), (
                stem + unit
            )


def test_thesis_anthropometry_and_geometry(thesis):
    assert float(thesis.body.inertia) == pytest.approx(0.5 * (0.87**2 * 75 + 1.89))
    assert float(thesis.body.gravity_coefficient) == pytest.approx(0.5 * 75 * 9.81 * 0.87)
    np.testing.assert_allclose(thesis.geometry.d, [0.12847, 0.07447, 0.07976, 0.05837])
    np.testing.assert_allclose(np.degrees(thesis.geometry.alpha), [26.88, 102, 55, 55])
    ranges = P.thesis_ranges()
    for name, (low, high) in ranges.items():  # Appendix D's choice lies inside Table 3.3
        assert low - 1e-12 <= float(P.get(thesis, name)) <= high + 1e-12, name


def test_get_set_round_trip_and_pytree(thesis):
    changed = P.set(thesis, "k_b_CD", 1.0)
    assert float(P.get(changed, "k_b_CD")) == 1.0
    assert float(P.get(thesis, "k_b_CD")) == 819000.0
    assert float(P.get(P.set(thesis, "m", 80.0), "m")) == 80.0
    # the same structure under jit/vmap
    scales = jnp.array([0.5, 1.0])
    k = jax.vmap(lambda s: thesis.scaled(s, 1.0).tissue.stiffness)(scales)
    np.testing.assert_allclose(k[0], 0.5 * thesis.tissue.stiffness)
    with pytest.raises(P.ParameterError, match="unknown parameter name 'k_x_CD'"):
        P.get(thesis, "k_x_CD")


def test_save_load_round_trip(thesis, tmp_path):
    path = tmp_path / "p.json"
    P.save(thesis, path)
    assert P.load(path).to_dict() == pytest.approx(thesis.to_dict(), rel=1e-15)
    with pytest.raises(FileExistsError):
        P.save(thesis, path)


def _document(thesis):
    return {
        "parameters": {
            n: {"value": v, "unit": P._SI_UNITS[split_name(n)[0]]}
            for n, v in thesis.to_dict().items()
        }
    }


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d["parameters"].pop("k_b_CD"), r"missing parameter\(s\) \['k_b_CD'\]"),
        (
            lambda d: d["parameters"].update(k_z_AB={"value": 1, "unit": "N/m"}),
            r"unknown parameter\(s\) \['k_z_AB'\]",
        ),
        (
            lambda d: d["parameters"]["k_a_AB"].update(value=-5.0),
            "k_a_AB = -5.0 must not be negative",
        ),
        (lambda d: d["parameters"]["m"].update(value=0.0), "m = 0.0 must be positive"),
        (lambda d: d["parameters"]["m_a_GH"].update(value=0.0), "m_a_GH = 0.0 must be positive"),
        (
            lambda d: d["parameters"]["alpha_AB"].update(unit="degrees"),
            "alpha_AB' has unit 'degrees'",
        ),
        (lambda d: d["parameters"]["h"].update(value="tall"), "h' has value 'tall'"),
        (lambda d: d["parameters"]["d_EF"].update(value=-0.01), "d_EF = -0.01 must be positive"),
        (
            lambda d: d["parameters"].update(
                {"d_CD": {"value": 0.332, "unit": "m"}, "alpha_CD": {"value": 0.0, "unit": "rad"}}
            ),
            "unit CD .* no real positive length",
        ),
    ],
)
def test_bad_parameter_files_name_the_problem(thesis, tmp_path, edit, message):
    document = _document(thesis)
    edit(document)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(document))
    with pytest.raises(P.ParameterError, match=message) as info:
        P.load(path)
    assert str(path) in str(info.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(P.ParameterError, match="no such parameter file"):
        P.load(tmp_path / "absent.json")
    (tmp_path / "x.json").write_text("{not json")
    with pytest.raises(P.ParameterError, match="not valid JSON"):
        P.load(tmp_path / "x.json")
