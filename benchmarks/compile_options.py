"""What XLA's compiler options buy a cold start, and what they cost a run (``cold_cli_s``).

    python benchmarks/compile_options.py [--rounds 2] [--variants default,"loop emitters"]

A cold ``stance simulate`` spends most of its time in XLA's CPU compiler (``docs/benchmarks.md``,
"Start-up"), so each variant below sets ``XLA_FLAGS`` for a whole process and times, interleaved:

* the cold command (a fresh ``STANCE_JAX_CACHE``) and a warm one after it (the same cache), whole
  processes, as ``case_startup`` of ``benchmarks/run.py`` does;
* in one process without a persistent cache: the compile and the run of the default 100-s solve of
  the thesis set, and of a 64-point ``vmap`` sweep of the full model (20 s, its default settings):
  what the option costs every later run of a program.

Results: ``benchmarks/compile_options.json``; discussed in ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("PJRT_NPROC", "1")  # no LAPACK deadlock: docs/troubleshooting.md

import numpy as np

from run import HERE, _stance_command, cpu_model, log

VARIANTS = {
    "default": "",
    "LLVM -O1": "--xla_backend_optimization_level=1",
    "no expensive LLVM passes": "--xla_llvm_disable_expensive_passes=true",
    "no algebraic simplifier": "--xla_disable_hlo_passes=algsimp",
    "parallel codegen in 2 parts": "--xla_cpu_parallel_codegen_split_count=2",
    "loop emitters": "--xla_cpu_use_fusion_emitters=false",
}

PROBE = r"""
import json, time
import jax, jax.numpy as jnp, numpy as np
from stance_jax.model import FullModel
from stance_jax.model.params import thesis_parameters
from stance_jax.simulate import sample_times, solve

model, params = FullModel(), thesis_parameters()

def timed(f, *args):
    start = time.perf_counter()
    jax.block_until_ready(f(*args))
    return time.perf_counter() - start

def programs():
    single_ts, sweep_ts = sample_times(100.0), sample_times(20.0)
    z0 = model.initial_state(0.01, params)
    single = jax.jit(lambda p: solve(model, p, z0, single_ts).state[:, 0])
    scales = jnp.linspace(0.6, 1.4, 64)
    def point(scale):
        p = params.scaled(scale, 1.0)
        return solve(model, p, model.initial_state(0.01, p), sweep_ts).state[:, 0]
    sweep = jax.jit(jax.vmap(point))
    return {"single": (single, params), "sweep_64": (sweep, scales)}

out = {}
for name, (f, arg) in programs().items():
    start = time.perf_counter()
    compiled = f.lower(arg).compile()
    out[name + "_compile_s"] = time.perf_counter() - start
    runs = [timed(compiled, arg) for _ in range(4)]
    out[name + "_run_s"] = float(np.median(runs[1:]))
    out[name + "_checksum"] = float(jnp.sum(compiled(arg)))
print(json.dumps(out))
"""


def _environment(flags: str, cache: str | None) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = " ".join(filter(None, [env.get("XLA_FLAGS", ""), flags]))
    if cache is not None:
        env["STANCE_JAX_CACHE"] = cache
    return env


def _command_s(cmd: list[str], env: dict) -> float:
    start = time.perf_counter()
    result = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=HERE.parent)
    if result.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({result.returncode}): {result.stderr[-600:]}")
    return time.perf_counter() - start


def measure(rounds: int, variants: list[str]) -> dict:
    rows = {
        name: {"xla_flags": VARIANTS[name], "cold_cli_s": [], "warm_cli_s": [], "probe": []}
        for name in variants
    }
    simulate = _stance_command() + ["simulate", "--json"]
    for r in range(rounds):
        names = list(rows)
        for name in names[r % len(names) :] + names[: r % len(names)]:
            with tempfile.TemporaryDirectory() as cache:
                env = _environment(VARIANTS[name], cache)
                rows[name]["cold_cli_s"].append(_command_s(simulate, env))
                rows[name]["warm_cli_s"].append(_command_s(simulate, env))
            probe = subprocess.run(
                [sys.executable, "-c", PROBE],
                env=_environment(VARIANTS[name], None),
                capture_output=True,
                text=True,
                check=True,
                cwd=HERE.parent,
            )
            rows[name]["probe"].append(json.loads(probe.stdout.strip().splitlines()[-1]))
            log(
                f"{name}: cold {rows[name]['cold_cli_s'][-1]:.2f} s, warm "
                f"{rows[name]['warm_cli_s'][-1]:.2f} s, probe {rows[name]['probe'][-1]}"
            )
    reference = rows["default"]["probe"][0]
    for row in rows.values():
        for key in ("single", "sweep_64"):
            difference = abs(row["probe"][0][f"{key}_checksum"] - reference[f"{key}_checksum"])
            row[f"{key}_checksum_difference"] = difference
        row["median"] = {k: float(np.median(row[k])) for k in ("cold_cli_s", "warm_cli_s")} | {
            k: float(np.median([p[k] for p in row["probe"]]))
            for k in reference
            if not k.endswith("checksum")
        }
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument(
        "--variants",
        type=lambda text: text.split(","),
        default=list(VARIANTS),
        help=f"comma-separated, from: {', '.join(VARIANTS)} (default: all; 'default' first)",
    )
    parser.add_argument("--out", type=pathlib.Path, default=HERE / "compile_options.json")
    args = parser.parse_args(argv)
    if args.variants[0] != "default" or not set(args.variants) <= set(VARIANTS):
        parser.error(f"--variants: 'default' first, then any of {list(VARIANTS)}")
    rows = measure(args.rounds, args.variants)
    result = {
        "when": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "machine": cpu_model(),
        "load_average": os.getloadavg(),
        "rounds": args.rounds,
        "variants": rows,
    }
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(
        "| variant | cold `stance simulate` (s) | warm (s) | compile, 100-s solve (s) | "
        "its run (ms) | compile, 64-point sweep (s) | its run (ms) | checksum difference |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, row in rows.items():
        m = row["median"]
        print(
            f"| {name} | {m['cold_cli_s']:.2f} | {m['warm_cli_s']:.2f} | "
            f"{m['single_compile_s']:.2f} | {1e3 * m['single_run_s']:.1f} | "
            f"{m['sweep_64_compile_s']:.2f} | {1e3 * m['sweep_64_run_s']:.0f} | "
            f"{max(row['single_checksum_difference'], row['sweep_64_checksum_difference']):.1e} |"
        )


if __name__ == "__main__":
    main()
