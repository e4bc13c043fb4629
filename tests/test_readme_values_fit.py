"""The README's fit written on values (``fit.fit`` with an optax solver) runs as shown, and its
result equals the default solver's far inside the standard errors."""

import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
RECORDING = ROOT.parent / "shared" / "data" / "forceplate" / "control_1_trial_0.tsv"


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- readme-example: values -->\s*```python\n(.*?)```", text, re.S)
    assert block, "README.md lost its values example"
    return "\n".join(
        line[2:] if line.startswith("  ") else line for line in block.group(1).splitlines()
    )


@pytest.mark.slow
@pytest.mark.skipif(not RECORDING.exists(), reason="../shared/data is absent (CI has it)")
def test_readme_values_fit_runs_and_agrees_with_the_default_solver(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    namespace = {}
    exec(compile(readme_example(), "README.md", "exec"), namespace)
    bfgs, sgd = namespace["bfgs"], namespace["sgd"]
    assert "converged" in capsys.readouterr().out
    assert sgd.options["method"] == "optax" and bfgs.options["method"] == "bfgs"
    for name, value in bfgs.estimates.items():
        assert abs(sgd.estimates[name] - value) < 0.05 * bfgs.std_errors[name], name
    # the README's numbers: total stiffness 1.03 m g h, delay 0.191 s
    assert sgd.derived["total"]["per_mgh"] == pytest.approx(1.03, abs=0.01)
    assert sgd.estimates["control_delay"] == pytest.approx(0.191, abs=0.001)
