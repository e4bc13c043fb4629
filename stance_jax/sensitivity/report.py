"""The result of a sensitivity computation and its report: tables (Markdown, CSV, JSON) and
figures."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import pathlib

import numpy as np

from ..io.files import json_ready, write_text_atomic
from ..model.names import UNITS, describe_parameter
from .metrics import METRICS

REPORT_FILES = (
    "sensitivities.md",
    "sensitivities.csv",
    "sensitivities.json",
    "sensitivity_bars.png",
    "sensitivity_heatmap.png",
)
"""The files :func:`save_report` writes."""


@dataclasses.dataclass(frozen=True)
class Sensitivities:
    """Metric values and their elasticities ``elasticity[i, j] = d ln metric_i / d ln p_j``.

    ``undefined`` maps a metric whose elasticities do not exist to the reason (its row is NaN);
    ``sway_eigenvalue`` is the linearisation's sway eigenvalue (None where the linear family was not
    computed): with a positive real part the stance is unstable (:attr:`stable`, :meth:`warnings`)
    and ``sway_frequency`` is its divergence rate, not a frequency.
    """

    metrics: tuple[str, ...]
    parameters: tuple[str, ...]
    values: np.ndarray
    elasticity: np.ndarray
    undefined: dict[str, str]
    sway_eigenvalue: complex | None = None

    @property
    def stable(self) -> bool | None:
        """Whether the sway eigenvalue has a negative real part (None: not computed)."""
        return None if self.sway_eigenvalue is None else bool(self.sway_eigenvalue.real < 0)

    def warnings(self) -> list[str]:
        """One sentence if the set is unstable: what ``sway_frequency`` then measures."""
        if self.stable is not False:
            return []
        lam = self.sway_eigenvalue
        kind = "real" if lam.imag == 0 else "complex"
        return [
            f"the set is unstable: the sway eigenvalue {lam.real:.4g}{lam.imag:+.4g}i is {kind} "
            "with a positive real part, so the upright stance falls; sway_frequency is |lambda| = "
            f"{abs(lam):.4g} 1/s, a divergence rate rather than a frequency, and "
            "sway_damping_ratio is negative"
        ]

    def describe(self, metric: str) -> tuple[str, str]:
        """(unit, description) of a metric, named for what it measures at this set (unstable
        sets)."""
        if self.stable is False and metric == "sway_frequency":
            return (
                "1/s",
                "|lambda| of the unstable sway eigenvalue: a divergence rate, not a frequency",
            )
        if self.stable is False and metric == "sway_damping_ratio":
            return (
                "1",
                "-Re(lambda)/|lambda| of the unstable sway eigenvalue (negative: the sway grows)",
            )
        return METRICS[metric].unit, METRICS[metric].description

    def value(self, metric: str) -> float:
        return float(self.values[self.metrics.index(metric)])

    def of(self, metric: str) -> dict[str, float]:
        """``{parameter: elasticity}`` of one metric."""
        row = self.elasticity[self.metrics.index(metric)]
        return {p: float(e) for p, e in zip(self.parameters, row)}

    def as_dict(self) -> dict[str, dict[str, float]]:
        """``{metric: {parameter: elasticity}}`` of the defined metrics."""
        return {m: self.of(m) for m in self.metrics if m not in self.undefined}

    def group_sum(self, metric: str, *, unit: str | None = None, kind: str | None = None) -> float:
        """Sum of the elasticities of ``metric`` over the parameters of a unit and/or kind
        (kind matched as a substring of :func:`describe_parameter`'s kind, e.g. ``stiffness``)."""
        total = 0.0
        for name, e in self.of(metric).items():
            group, k = describe_parameter(name)
            if (unit is None or group == unit) and (kind is None or kind in k):
                total += e
        return total

    def ranked(self, metric: str) -> list[tuple[str, float]]:
        """``(parameter, elasticity)`` by decreasing magnitude."""
        return sorted(self.of(metric).items(), key=lambda item: -abs(item[1]))

    def rows(self) -> list[dict]:
        """The ranked table: one row per defined metric and parameter."""
        out = []
        for m in self.metrics:
            if m in self.undefined:
                continue
            for rank, (p, e) in enumerate(self.ranked(m), start=1):
                group, kind = describe_parameter(p)
                out.append(
                    {
                        "metric": m,
                        "rank": rank,
                        "parameter": p,
                        "group": group,
                        "kind": kind,
                        "elasticity": e,
                    }
                )
        return out

    def to_csv(self) -> str:
        buffer = io.StringIO()
        writer = csv.DictWriter(
            buffer,
            ["metric", "rank", "parameter", "group", "kind", "elasticity"],
            lineterminator="\n",
        )
        writer.writeheader()
        for row in self.rows():
            writer.writerow({**row, "elasticity": f"{row['elasticity']:.10g}"})
        return buffer.getvalue()

    def to_json_dict(self) -> dict:
        return {
            "sensitivities": self.as_dict(),
            "metrics": {
                m: {"value": float(v), **dict(zip(("unit", "description"), self.describe(m)))}
                for m, v in zip(self.metrics, self.values)
            },
            "stable": self.stable,
            "sway_eigenvalue": None
            if self.sway_eigenvalue is None
            else [self.sway_eigenvalue.real, self.sway_eigenvalue.imag],
            "warnings": self.warnings(),
            "undefined": dict(self.undefined),
            "parameters": list(self.parameters),
            "ranked": self.rows(),
            "reading": self.reading(),
        }

    def to_markdown(self, top: int = 10) -> str:
        lines = ["# Sensitivities (elasticities d ln metric / d ln parameter)", ""]
        lines += ["| metric | value | unit |", "|---|---|---|"]
        lines += [
            f"| {m} | {v:.6g} | {self.describe(m)[0]} |" for m, v in zip(self.metrics, self.values)
        ]
        lines.append("")
        lines += [f"**Warning**: {w}." for w in self.warnings()] + ([""] if self.warnings() else [])
        for m in self.metrics:
            lines.append(f"## {m}")
            lines.append("")
            if m in self.undefined:
                lines += [f"Undefined: {self.undefined[m]}", ""]
                continue
            lines += ["| rank | parameter | group | kind | elasticity |", "|---|---|---|---|---|"]
            for rank, (p, e) in enumerate(self.ranked(m)[:top], start=1):
                group, kind = describe_parameter(p)
                lines.append(f"| {rank} | {p} | {group} | {kind} | {e:+.4f} |")
            lines.append("")
        lines += ["## Reading", "", self.reading(), ""]
        return "\n".join(lines)

    def reading(self) -> str:
        """One paragraph on the largest entries (generated from the numbers)."""
        parts = [w[0].upper() + w[1:] + "." for w in self.warnings()]
        for m in self.metrics:
            if m in self.undefined:
                parts.append(f"{m} has no elasticities ({self.undefined[m]}).")
                continue
            top = ", ".join(f"{p} {e:+.2f}" for p, e in self.ranked(m)[:3])
            parts.append(f"{m} ({self.value(m):.4g} {self.describe(m)[0]}) moves most with {top}.")
        if "sway_frequency" in self.metrics and "sway_frequency" not in self.undefined:
            total = self.group_sum("sway_frequency", kind="stiffness")
            by_unit = {u: self.group_sum("sway_frequency", unit=u, kind="stiffness") for u in UNITS}
            lead = max(by_unit, key=lambda u: abs(by_unit[u]))
            if total != 0:
                parts.append(
                    f"Of the summed stiffness elasticity of the sway frequency ({total:+.3f}), "
                    f"unit {lead} carries {by_unit[lead] / total:.0%} ("
                    + ", ".join(f"{u} {by_unit[u]:+.3f}" for u in UNITS)
                    + ")."
                )
        parts.append(
            "An elasticity of +1 means a 1 % rise of the parameter raises the metric by 1 %; "
            "zero-valued parameters (the CD ligament of the thesis set) have elasticity 0 "
            "by definition."
        )
        return " ".join(parts)


def save_report(
    result: Sensitivities, folder: str | os.PathLike, extra: dict | None = None
) -> list[str]:
    """Write :data:`REPORT_FILES` into ``folder`` (replacing them, each atomically); return the
    names.

    ``extra`` is merged into the JSON document; non-finite numbers are written as ``null``.
    """
    from ..plots.sensitivity import bar_chart, heat_map  # matplotlib only when figures are written

    folder = pathlib.Path(folder)
    document = json_ready({**result.to_json_dict(), **(extra or {})}, "null")
    write_text_atomic(folder / "sensitivities.md", result.to_markdown(), overwrite=True)
    write_text_atomic(folder / "sensitivities.csv", result.to_csv(), overwrite=True)
    write_text_atomic(folder / "sensitivities.json", json.dumps(document, indent=1), overwrite=True)
    bar_chart(result, folder / "sensitivity_bars.png")
    heat_map(result, folder / "sensitivity_heatmap.png")
    return list(REPORT_FILES)
