"""Write ``08_experiment_design.ipynb`` (without outputs): ``python notebooks/make_08_experiment_design.py``."""

import pathlib

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell("""# 08 — Experiment design: the perturbation that measures the tissue

Which perturbation tells a subject's passive tissue stiffness from its neural feedback?  The expected
Fisher information of the known-input likelihood (the one `stance fit` uses on a perturbed trace) is
a differentiable function of the stimulus; `fit.design` computes it exactly in the frequency domain
and optimises the stimulus with optax (`docs/design.md`).

1. the information of a multisine: which lines carry it (its gradient in the line powers);
2. designs for a push, a surface tilt and a visual tilt against a flat multisine and Peterka's PRTS,
   under the same limits (0.5 deg rms of forced sway; 30 N m, 2 deg, 5 deg rms of stimulus);
3. what a minute of testing buys;
4. a design robust to what is not known yet (a prior over the subject).

Everything is synthetic; nothing is read from `../shared/data`."""),
    nbf.v4.new_code_cell("""%matplotlib inline
import os, math, time
os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import numpy as np
import matplotlib.pyplot as plt

from stance_jax.cli._common import setup_compilation_cache
from stance_jax.stimulus import PRTS, ExternalTorque, Multisine, SurfaceTilt, VisualTilt
from fit.design import Constraints, Truth, assess, design, experiment, line_information
from fit.design.criteria import criterion
from fit.design.prior import truth_prior

setup_compilation_cache()
T_START = time.perf_counter()
truth = Truth()  # passive 0.73 m g h, K_p 0.63 m g h, K_d 250 N m s/rad, tau 0.15 s, W_P 0.7, W_V 0.2
e = experiment(truth)
print(dict(zip(e.names, np.asarray(e.values).round(4))))"""),
    nbf.v4.new_markdown_cell("""## 1. Where the information is

For a multisine with line amplitudes `a_l` the information is `F(a) = F_noise + sum_l a_l^2 M_l`,
linear in the powers and blind to the phases.  The gradient of the passive stiffness' variance with
respect to each line's power says where a newton-metre of push buys the most; here for a flat
0.05-3 Hz multisine scaled to 0.5 deg rms of sway."""),
    nbf.v4.new_code_cell("""flat = Multisine.design(20.0, 0.05, 3.0)
f = flat.frequencies()
info = line_information(e, ExternalTorque, f, 180.0).only(("passive_stiffness",))
limits = Constraints(math.radians(0.5), stimulus_rms=30.0)
a = jnp.asarray(assess(e, ExternalTorque, flat, limits, 180.0).signal.amplitudes)
variance = lambda p: criterion(info, jnp.sqrt(p), "A")  # (SE / value)^2
gain = -jax.grad(variance)(a**2) / variance(a**2)  # relative fall of the variance per N^2 m^2 of power
per_sway = gain / np.abs(np.asarray(info.transfer))**2  # ... per rad^2 of forced sway
fig, ax = plt.subplots(figsize=(7.5, 3.2))
ax.semilogy(f, per_sway / per_sway.max(), "o", ms=3)
ax.set_xlabel("frequency (Hz)"); ax.set_ylabel("variance reduction per sway power (rel.)")
fig.tight_layout(); plt.show()
print(f"most informative line per unit of sway: {f[int(np.argmax(per_sway))]:.2f} Hz")"""),
    nbf.v4.new_markdown_cell("""## 2. Designs for each kind

`design` optimises the amplitudes (Adam from four spectral shapes, which must agree) and the phases
(for a low peak), then scales onto the limits; `assess` puts the flat multisine and the PRTS under the
same limits."""),
    nbf.v4.new_code_cell("""LIMITS = {ExternalTorque: ("N m", 30.0), SurfaceTilt: ("deg", math.radians(2.0)),
          VisualTilt: ("deg", math.radians(5.0))}
results = {}
fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
for ax, (kind, (unit, limit)) in zip(axes, LIMITS.items()):
    limits = Constraints(math.radians(0.5), stimulus_rms=limit)
    d = design(e, kind, limits)
    rows = {"designed": d.assessment,
            "flat multisine": assess(e, kind, Multisine.design(20.0, 0.05, 3.0), limits, 180.0),
            "PRTS": assess(e, kind, PRTS(1.0), limits, 180.0)}
    results[kind.name] = rows
    to_unit = (lambda x: x) if unit == "N m" else math.degrees
    for label, r in rows.items():
        print(f"{kind.name:8s} {label:15s} passive SE {r.std_errors['passive_stiffness']:.3g} m g h, "
              f"sway {math.degrees(r.sway_rms):.2f} deg rms, stimulus {to_unit(r.stimulus_rms):.3g} {unit} rms, "
              f"crest factor {r.crest_factor:.2f}")
    print(f"{kind.name:8s} converged {d.converged}")
    for label, r in list(rows.items())[:2]:
        fr, X = r.signal.spectrum()
        ax.semilogy(fr, [to_unit(x) for x in np.abs(X)], "o" if label == "designed" else "s", ms=3, label=label)
    ax.set_title(kind.name, fontsize=9); ax.set_xlabel("frequency (Hz)"); ax.set_ylabel(f"amplitude ({unit})")
axes[0].legend(fontsize=8)
fig.tight_layout(); plt.show()
for kind, rows in results.items():
    ratio = rows["flat multisine"].std_errors["passive_stiffness"] / rows["designed"].std_errors["passive_stiffness"]
    print(f"{kind}: the design measures the passive stiffness {ratio:.1f}x more precisely than the flat multisine")
assert results["torque"]["flat multisine"].std_errors["passive_stiffness"] >= 3 * results["torque"]["designed"].std_errors["passive_stiffness"]"""),
    nbf.v4.new_markdown_cell("""## 3. What a minute buys

The information grows with the number of periods, so standard errors fall as `T^-1/2`; the design
for 60, 180 and 600 s (the same lines, 20 s period)."""),
    nbf.v4.new_code_cell("""limits = Constraints(math.radians(0.5), stimulus_rms=30.0)
for T in (60.0, 180.0, 600.0):
    d = design(e, ExternalTorque, limits, duration_s=T)
    se = d.assessment.std_errors["passive_stiffness"]
    print(f"{T:5.0f} s: passive SE {se:.4f} m g h; SE x sqrt(T / 180 s) = {se * math.sqrt(T / 180):.4f}")"""),
    nbf.v4.new_markdown_cell("""## 4. Robust to what is not known yet

A design is optimal for the truth it was given.  Before the experiment the passive stiffness and the
delay are what it is meant to find, so the Bayesian design averages the criterion over a prior (the
active fits' 0.6 +/- 0.3 m g h passive stiffness and tau 0.15 +/- 0.04 s): its mean variance over
the prior's draws is compared with that of the design for the prior's mean alone."""),
    nbf.v4.new_code_cell("""nominal, draws = truth_prior({"passive_stiffness_mgh": {"mean": 0.6, "sd": 0.3},
                              "control_delay": {"mean": 0.15, "sd": 0.04}}, 16, seed=0)
prior = jax.vmap(experiment)(draws)
e0 = experiment(nominal)
robust = design(e0, ExternalTorque, limits, prior=prior)
plain = design(e0, ExternalTorque, limits)
infos = jax.vmap(lambda x: line_information(x, ExternalTorque, f, 180.0))(prior).only(("passive_stiffness",))
def mean_cv2(d):
    a = jnp.asarray(d.assessment.signal.amplitudes)
    return float(jnp.mean(jax.vmap(lambda i: criterion(i, a, "A"))(infos)))
print(f"mean (SE / value)^2 over the prior: Bayesian design {mean_cv2(robust):.4g}, nominal design {mean_cv2(plain):.4g}")
assert mean_cv2(robust) <= mean_cv2(plain) * (1 + 1e-3)
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")"""),
]

nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
path = pathlib.Path(__file__).with_name("08_experiment_design.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
