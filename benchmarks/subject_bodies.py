"""The bodies of the 10 force-plate subjects of ../shared/data (docs/subjects.md): mass from the
plates (mean total vertical force / g, averaged over each subject's trials), height from
heights_m.tsv, and what stance_jax.model.anthropometry makes of them: h, m g h, I_zz and the
passive elastic stiffness of the thesis tissue on each body.  Writes subject_bodies.json beside
this file and prints the Markdown table of docs/subjects.md.  Needs the shared recordings."""

from __future__ import annotations

import collections
import json
import pathlib
import sys

HERE = pathlib.Path(__file__).resolve().parent
PLATES = HERE.parent.parent / "shared" / "data" / "forceplate"


def bodies() -> list[dict]:
    """One row per subject: its trials' masses and the body of their mean."""
    from fit.derived import passive_elastic_stiffness
    from stance_jax.io import read_forceplate
    from stance_jax.model import anthropometry as A
    from stance_jax.model import thesis_parameters

    if not PLATES.is_dir():
        sys.exit(f"subject_bodies.py needs the force-plate recordings at {PLATES}")
    masses = collections.defaultdict(list)
    for path in sorted(PLATES.glob("*_trial_*.tsv")):
        masses[path.stem.rsplit("_trial_", 1)[0]].append(
            read_forceplate(path).metadata["mass_from_force_kg"]
        )
    heights = dict(line.split() for line in (PLATES / A.HEIGHTS_FILE).read_text().splitlines())
    thesis = thesis_parameters()
    rows = []
    for subject, trials in masses.items():
        mass, height = sum(trials) / len(trials), float(heights[subject])
        body = A.SubjectBody(mass, height, source="force plates + heights_m.tsv")
        params = A.subject_params(thesis, body)
        rows.append(
            {"subject": subject, "trial_masses_kg": trials}
            | A.describe(params, body.source, body)
            | {"passive_elastic_Nm_per_rad": float(passive_elastic_stiffness(params))}
        )
    return rows


def markdown(rows: list[dict]) -> str:
    lines = [
        "| subject | mass (kg) | height (m) | h (m) | m g h (N m/rad) | I_zz (kg m²) "
        "| passive (N m/rad) | passive / m g h |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        passive = r["passive_elastic_Nm_per_rad"]
        lines.append(
            f"| {r['subject']} | {r['mass_kg']:.1f} | {r['height_m']:.2f} | "
            f"{r['com_height_m']:.3f} | {r['mgh_Nm_per_rad']:.0f} | {r['inertia_kg_m2']:.2f} | "
            f"{passive:.0f} | {passive / r['mgh_Nm_per_rad']:.2f} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    table = bodies()
    (HERE / "subject_bodies.json").write_text(json.dumps(table, indent=1) + "\n")
    print(markdown(table))
