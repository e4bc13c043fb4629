"""Write ``09_group_comparison.ipynb`` (without outputs): ``python notebooks/make_09_group_comparison.py``."""

import pathlib

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell("""# 09 — Subjects and groups: shrinkage, group means and their difference

Researchers compare groups (patients and controls, before and after therapy) and want the
difference with its uncertainty from every trial of every subject.  `fit.hierarchy` combines the
per-trial fits in a three-level normal model (trials within subjects within groups) sampled by NUTS
(`docs/groups.md`):

1. a simulated study with a known difference in the feedback delay: the interval covers it, and the
   subjects' shrunk estimates are closer to their true delays than their trial means;
2. how the legs of the shared force-plate recordings share the weight and the corrective torque.

Part 2 reads `../shared/data` and is skipped without it."""),
    nbf.v4.new_code_cell("""%matplotlib inline
import os, math, pathlib, time
os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import matplotlib.pyplot as plt

from fit.hierarchy import Quantity, compare_groups, simulated_study

T_START = time.perf_counter()"""),
    nbf.v4.new_markdown_cell("""## 1. A known difference

Two groups of 20 subjects x 3 trials; the second group's delay is 0.03 s longer (0.18 s against
0.21 s), subjects scatter by 15 % about their group, trials by 8 % about their subject, and each
trial's estimate has the standard error of a 60 s trial (0.03 s)."""),
    nbf.v4.new_code_cell("""# one study (fit.hierarchy.simulate: the model's second stage); at this size about one in six
# leaves zero inside the interval
trials, own = simulated_study(seed=1)
report, table = compare_groups(trials, [Quantity("tau", "s")])
d = report["difference"]["tau"]
print(f"sampler converged {report['sampler']['converged']} (R-hat {report['sampler']['r_hat_max']:.4f})")
print(f"difference patients - controls: {d['estimate']:.4f} s, 95 % interval {d['interval_95'][0]:.4f} .. {d['interval_95'][1]:.4f} (truth 0.03)")
raw = np.array([s["tau"]["trial_mean"] for g in report["groups"].values() for s in g["subjects"].values()])
shrunk = np.array([s["tau"]["estimate"] for g in report["groups"].values() for s in g["subjects"].values()])
truth = np.array([own[n] for g in report["groups"].values() for n in g["subjects"]])
rms_raw, rms_shrunk = (float(np.sqrt(np.mean((x - truth) ** 2))) for x in (raw, shrunk))
print(f"rms error of the subjects' delays: trial means {rms_raw:.4f} s, shrunk {rms_shrunk:.4f} s")
assert d["interval_95"][0] < 0.03 < d["interval_95"][1] and d["interval_95"][0] > 0
assert rms_shrunk < rms_raw"""),
    nbf.v4.new_code_cell("""fig, ax = plt.subplots(figsize=(7, 3.5))
ax.plot(truth, raw, "o", mfc="none", label="mean of the subject's trials")
ax.plot(truth, shrunk, "o", label="hierarchical (shrunk)")
ax.plot([0.12, 0.3], [0.12, 0.3], "k:", lw=0.8)
ax.set_xlabel("true delay of the subject (s)"); ax.set_ylabel("estimate (s)"); ax.legend()
fig.tight_layout(); plt.show()"""),
    nbf.v4.new_markdown_cell("""## 2. Both legs

Each plate's weight share and its share of the corrective ankle torque in the 0.05-2 Hz sway band
(`stance_jax.analysis.legs`, `docs/legs.md`), dominant against non-dominant."""),
    nbf.v4.new_code_cell("""from stance_jax.analysis.legs import leg_shares
from stance_jax.io import read_trace
shared = pathlib.Path("../../shared/data/forceplate")
if shared.is_dir():
    shares = [leg_shares(read_trace(p, "forceplate")) for p in sorted(shared.glob("control_*_trial_*.tsv"))]
    for field in ("weight_share", "torque_share"):
        x = np.array([s["dominant"][field] for s in shares])
        print(f"dominant leg's {field}: mean {x.mean():.3f}, SD over trials {x.std(ddof=1):.3f} ({len(x)} trials)")
else:
    print("../shared/data is absent: part 2 skipped")
print(f"notebook run time {time.perf_counter() - T_START:.0f} s")"""),
]

nb = nbf.v4.new_notebook(
    cells=cells,
    metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}},
)
path = pathlib.Path(__file__).with_name("09_group_comparison.ipynb")
nbf.write(nb, path)
print(f"wrote {path}")
