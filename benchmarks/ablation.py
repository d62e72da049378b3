"""Ablation of the paper's design choices on the two obstacle scenarios (a Markdown table).

Run: ``python benchmarks/ablation.py [--out FILE] [--seeds N]``. Each row changes one setting from the
defaults (the paper's choices where it makes one: twin on, bracket weight 1, own velocity, no
hysteresis, horizontal plane; and this project's twin retirement under noise). Columns, on the paper's
scenario:

* ``dv after``: ``|mean velocity at the end - mean velocity just before the first avoidance|`` (m/s);
* ``max form. err``: the largest formation error (sum over pairs of ``|log(gbar_ij^-1 g_ij)|``) while
  any AUV is in an avoidance episode;
* ``min clear.``: the smallest 3D clearance to any obstacle surface (m; safety radius 0.3);
* ``switches``: on/off switchings of the gyroscopic terms, all AUVs together;

and on its ``_disturbed`` variant (current, drag, thrust limits, model error, sensing noise) over
``N`` seeds (10 by default), with the same row setting on top of the file's:

* ``collided``: episodes in which some AUV's safety sphere touched an obstacle or another AUV's;
* ``least clear.``: the smallest 3D clearance over all seeds (m);
* ``twins left``: twins still alive at the end, summed over seeds (a twin that never retires keeps
  its AUV out of the formation).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import auv_env
from auv_env.metrics import chattering, clearances, formation_error, inertial_velocity, rollout_metrics

VARIANTS = [
    ("defaults (paper)", ["controller.obstacle_velocity=own"]),
    ("twin off", ["controller.virtual_twin=false"]),
    ("bracket weight 0", ["controller.bracket_weight=0.0"]),
    ("bracket weight 0.5", ["controller.bracket_weight=0.5"]),
    ("relative velocity", ["controller.obstacle_velocity=relative"]),
    ("hysteresis 0.3 m + 0.2 rad", ["controller.hysteresis=0.3", "controller.hysteresis_angle=0.2"]),
    ("vertical plane", ["controller.avoidance_plane=vertical"]),
    ("twin: no noise margin", ["controller.twin_noise_margin=0.0"]),
    ("twin: no dwell", ["controller.twin_dwell=0.0"]),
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


def disturbed_row(scenario: str, overrides: list[str], seeds: int) -> dict:
    collided, least, left = 0, np.inf, 0
    for seed in range(seeds):
        r = auv_env.simulate(scenario, overrides=overrides, seed=seed)
        m = rollout_metrics(r)
        collided += m["collisions"] > 0
        least = min(least, m["min_clearance"])
        left += int(r.twin_active[-1].sum())
    return {"collided": collided, "least": least, "left": left}


def table(seeds: int = 10) -> str:
    lines = []
    for scenario in ("multi_obstacle", "moving_obstacle"):
        lines += [
            f"**{scenario}** (disturbed: `{scenario}_disturbed`, {seeds} seeds)",
            "",
            "| variant | dv after (m/s) | max form. err | min clear. (m) | switches "
            "| disturbed: collided | least clear. (m) | twins left |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, overrides in VARIANTS:
            m = row(scenario, overrides)
            d = disturbed_row(f"{scenario}_disturbed", overrides, seeds)
            lines.append(
                f"| {name} | {m['dv']:.4f} | {m['max_err']:.2f} | {m['min_clear']:.3f} | {m['switches']} "
                f"| {d['collided']}/{seeds} | {d['least']:.2f} | {d['left']} |"
            )
        lines.append("")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    parser.add_argument("--seeds", type=int, default=10, help="seeds of the disturbed column")
    args = parser.parse_args(argv)
    text = table(args.seeds)
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
