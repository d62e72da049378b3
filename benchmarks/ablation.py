"""Ablation of the paper's design choices on the two obstacle scenarios (a Markdown table).

Run: ``python benchmarks/ablation.py [--out FILE]``. Each row changes one setting from the defaults
(the paper's choices where it makes one: twin on, bracket weight 1, own velocity, no hysteresis,
horizontal plane). Columns:

* ``dv after``: ``|mean velocity at the end - mean velocity just before the first avoidance|`` (m/s);
* ``max form. err``: the largest formation error (sum over pairs of ``|log(gbar_ij^-1 g_ij)|``) while
  any AUV is in an avoidance episode;
* ``min clear.``: the smallest 3D clearance to any obstacle surface (m; safety radius 0.3);
* ``switches``: on/off switchings of the gyroscopic terms, all AUVs together.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import auv_env
from auv_env.metrics import chattering, clearances, formation_error, inertial_velocity

VARIANTS = [
    ("defaults (paper)", []),
    ("twin off", ["controller.virtual_twin=false"]),
    ("bracket weight 0", ["controller.bracket_weight=0.0"]),
    ("bracket weight 0.5", ["controller.bracket_weight=0.5"]),
    ("relative velocity", ["controller.obstacle_velocity=relative"]),
    ("hysteresis 0.3 m + 0.2 rad", ["controller.hysteresis=0.3", "controller.hysteresis_angle=0.2"]),
    ("vertical plane", ["controller.avoidance_plane=vertical"]),
]


def row(scenario: str, overrides: list[str]) -> dict:
    r = auv_env.simulate(scenario, overrides=overrides)
    v = inertial_velocity(r.pose, r.twist).mean(axis=1)
    episode = (r.twin_active | r.avoiding).any(axis=1)
    first = int(np.flatnonzero(episode)[0]) if episode.any() else len(r.t) - 1
    err, _ = formation_error(r.pose, r.scenario.formation.slots)
    return {
        "dv": float(np.linalg.norm(v[-1] - v[max(first - 1, 0)])),
        "max_err": float(err[episode].max(initial=0.0)),
        "min_clear": float(clearances(r.pose, r.obstacle_center, r.obstacle_radius).min()),
        "switches": int(chattering(r.avoiding).sum()),
    }


def table() -> str:
    lines = []
    for scenario in ("multi_obstacle", "moving_obstacle"):
        lines += [
            f"**{scenario}**",
            "",
            "| variant | dv after (m/s) | max form. err | min clear. (m) | switches |",
            "|---|---:|---:|---:|---:|",
        ]
        for name, overrides in VARIANTS:
            m = row(scenario, overrides)
            lines.append(
                f"| {name} | {m['dv']:.4f} | {m['max_err']:.2f} | {m['min_clear']:.3f} | {m['switches']} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    args = parser.parse_args(argv)
    text = table()
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
