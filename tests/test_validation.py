"""One validation of parameter sets at the public entry points (docs/model.md, "Parameters").

The inputs checked include ``simulate(P.set(base, "m", -75.0), duration=5)``, ``k_b_CD = -1e5`` and
``scaled(nan, 1)`` (what they gave before the check: docs/troubleshooting.md).  Each raises
``ParameterError`` (a ``ValueError``) naming the parameter, its value and what was expected, before
anything is solved; traced parameters (under ``jit``/``vmap``) are left to the caller.
"""

import json

import jax
import numpy as np
import pytest

from fit import fit_trace
from stance_jax.analysis.linear import state_space
from stance_jax.cli import main
from stance_jax.io.trace import Trace
from stance_jax.model import params as P
from stance_jax.sensitivity import sensitivities
from stance_jax.simulate import simulate

BAD = [
    (lambda base: P.set(base, "m", -75.0), r"m = -75.0 must be positive \(expected > 0\)"),
    (
        lambda base: P.set(base, "k_b_CD", -1e5),
        r"k_b_CD = -100000.0 must not be negative \(expected >= 0\)",
    ),
    (lambda base: base.scaled(float("nan"), 1.0), r"k_a_AB = nan must be finite"),
    (lambda base: P.set(base, "h", float("inf")), r"h = inf must be finite"),
]


@pytest.mark.parametrize("make, message", BAD)
@pytest.mark.parametrize("entry", ["simulate", "state_space", "sensitivities", "fit"])
def test_impossible_parameters_are_refused_at_every_entry_point(thesis, make, message, entry):
    params = make(thesis)
    calls = {
        "simulate": lambda: simulate(params, duration=5.0),
        "state_space": lambda: state_space(params),
        "sensitivities": lambda: sensitivities(params, ["static_stiffness"]),
        "fit": lambda: fit_trace(Trace(np.arange(30) * 0.01, np.zeros(30), "trace"), base=params),
    }
    with pytest.raises(P.ParameterError, match=message):
        calls[entry]()
    assert issubclass(P.ParameterError, ValueError)


def test_traced_parameters_are_not_checked(thesis):
    """Under jit the values are not known: the check is the caller's (vmapped sweeps validate their
    points)."""
    a = jax.jit(lambda p: state_space(p).A)(thesis)
    assert a.shape == (18, 18)


def test_command_line_refuses_an_impossible_parameter_file_with_exit_2(tmp_path, capsys):
    document = {
        "parameters": {
            n: {"value": v, "unit": P._SI_UNITS[P.split_name(n)[0]]}
            for n, v in P.thesis_parameters().to_dict().items()
        }
    }
    document["parameters"]["k_a_AB"]["value"] = -5.0
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(document))
    code = main(["simulate", "--params", str(path), "--duration", "1", "--json"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "k_a_AB = -5.0 must not be negative" in err[0], err
