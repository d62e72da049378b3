"""The shield's table (issue #29): the study's protocol with every contender with and without the safety
shield, on fresh test seeds (``auv-env study shield``).

The contenders: the reference, the shipped ``residual_robust`` and plain PPO (``plain_field``), each bare
and as ``shielded:SPEC``, and three residuals trained with the shield in their env's step, flown
shielded as they were trained: ``residual_shielded`` (0.14: on ``auv_formation_v2``'s reward,
``training/configs/study/residual_shielded_p10.toml``), ``residual_shielded_v3`` (0.15: the same
configuration on v3's reward) and ``residual_neutral`` (0.15: that held to the formation's course,
``neutral = true``, ``training/configs/study/residual_shielded_neutral.toml``); the targets are judged
for all three. The test seeds are :data:`SHIELD_TEST_SEEDS` (7300-7319: not the study's 7100-7119,
which chose nothing but made the table that asked for the shield, nor the claims' 7200-7219), on the
study's scenarios and held-out layouts; the statistics and targets are the study's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from training.protocol import PROGRESS_KEPT
from training.study import MODELS, ContenderSet
from training.sweep_config import RELATIVE

__all__ = [
    "SHIELD_CONTENDERS",
    "SHIELD_LEARNED",
    "SHIELD_TEST_SEEDS",
    "choose_configuration",
    "configuration_scores",
]

SHIELD_TEST_SEEDS = tuple(range(7300, 7320))

SHIELD_CONTENDERS = (
    ContenderSet("reference", "reference", label="the paper's controller"),
    ContenderSet("shielded_reference", "shielded:reference", label="the reference, shielded"),
    ContenderSet("residual_robust", "residual", MODELS / "residual_robust", "the shipped robust residual"),
    ContenderSet(
        "shielded_residual_robust", "shielded:residual", MODELS / "residual_robust", "that residual, shielded"
    ),
    ContenderSet("plain_field", "ppo", MODELS / "plain_field", "plain PPO (no base policy)"),
    ContenderSet("shielded_plain_field", "shielded:ppo", MODELS / "plain_field", "plain PPO, shielded"),
    ContenderSet(
        "residual_shielded",
        "shielded:residual",
        MODELS / "residual_shielded",
        "the residual trained with the shield in the loop (0.14, v2 reward), shielded",
    ),
    ContenderSet(
        "residual_shielded_v3",
        "shielded:residual",
        MODELS / "residual_shielded_v3",
        "that residual's configuration trained on v3's reward (free, not neutral), shielded",
    ),
    ContenderSet(
        "residual_neutral",
        "shielded:residual",
        MODELS / "residual_neutral",
        "that residual held to the formation's course (neutral, v3 reward), shielded",
    ),
)
#: The contenders the targets are judged for.
SHIELD_LEARNED = ("residual_shielded", "residual_shielded_v3", "residual_neutral")


def configuration_scores(sweep_dir: str | Path) -> dict:
    """A finished sweep's kept models judged on their validation episodes (``trials/*/result.json``):
    validation collisions summed over seeds and scenarios, the (seed, scenario) pairs where the fleet
    kept less than :data:`~training.protocol.PROGRESS_KEPT` of the reference's progress, and the median
    over the seeds of the mean relative error; with what a comparison must share (``identity``: the
    trials' training seeds and the validation episodes)."""
    sweep_dir = Path(sweep_dir)
    record = sweep_dir / "sweep.json"
    if not record.is_file():
        raise ValueError(f"{sweep_dir}: not a sweep's directory (no sweep.json)")
    sweep = json.loads(record.read_text())
    trials = sweep["trials"]
    results = []
    for trial in trials:
        done = sweep_dir / "trials" / trial["name"] / "result.json"
        if not done.is_file():
            raise ValueError(f"{sweep_dir}: trial {trial['name']} has not finished (no {done.name}); finish "
                             "the sweep (auv-env sweep --resume) before comparing it")  # fmt: skip
        results.append(json.loads(done.read_text()))
    validations = [v for r in results for v in r["validation"].values()]
    if not all("progress_kept" in v and RELATIVE in v for v in validations):
        raise ValueError(
            f"{sweep_dir}: its results lack progress_kept or {RELATIVE} (a sweep of an older auv-env, or "
            f"one whose metric is not {RELATIVE}): it cannot be compared on progress"
        )
    errors = [np.mean([v[RELATIVE] for v in r["validation"].values()]) for r in results]
    return {
        "sweep": str(sweep_dir),
        "seeds": len(results),
        "collisions": float(sum(v["collisions"] for v in validations)),
        "progress_lost": int(sum(v["progress_kept"] < PROGRESS_KEPT for v in validations)),
        "pairs": len(validations),
        "median_relative_error": float(np.median(errors)),
        "identity": {
            "training_seeds": sorted(t["config"]["seed"] for t in trials),
            "validation": {k: sweep["validation"][k] for k in ("scenarios", "seeds")},
        },
    }


def choose_configuration(sweep_dirs) -> tuple[dict, list[dict]]:
    """The configuration to ship among finished sweeps of the same training seeds and validation
    episodes (else a ``ValueError``): fewest validation collisions, then fewest (seed, scenario) pairs
    that lost progress, then the lowest median relative error. Returns ``(chosen, every score)``."""
    scores = [configuration_scores(d) for d in sweep_dirs]
    for s in scores[1:]:
        if s["identity"] != scores[0]["identity"]:
            raise ValueError(
                f"{s['sweep']} and {scores[0]['sweep']} differ in their training seeds or validation "
                "episodes: they cannot be compared"
            )
    chosen = min(scores, key=lambda s: (s["collisions"], s["progress_lost"], s["median_relative_error"]))
    return chosen, scores


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m training.shield_study",
        description="choose the shielded residual's configuration on validation episodes",
    )
    parser.add_argument("action", choices=["choose"])
    parser.add_argument("sweeps", nargs="+", help="sweep output directories (runs/study/...)")
    args = parser.parse_args(argv)
    try:
        chosen, scores = choose_configuration(args.sweeps)
    except ValueError as err:
        parser.exit(2, f"python -m training.shield_study: {err}\n")
    print("| sweep | seeds | validation collisions | (seed, scenario) pairs that lost progress | "
          "median relative error |")  # fmt: skip
    print("|---|---:|---:|---:|---:|")
    for s in scores:
        print(
            f"| {s['sweep']} | {s['seeds']} | {s['collisions']:g} | {s['progress_lost']} of {s['pairs']} | "
            f"{s['median_relative_error']:.3g} |"
        )
    print(f"\nchosen: {chosen['sweep']}")


if __name__ == "__main__":
    main()
