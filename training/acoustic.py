"""The reference under an acoustic channel (design section 18): a sweep over TDMA cycle length and loss,
the shipped ``*_acoustic`` scenarios' targets, and the choice of the ``predictor``'s prediction.

``auv-env study acoustic [--out docs/acoustic] [--seeds N]`` flies every contender of
:data:`CONTENDERS` on each scenario of :data:`SWEEP_SCENARIOS`, under exact exchange (the paper's) and
under every channel of the grid :data:`CYCLES` x :data:`LOSSES`, on the test seeds
:data:`ACOUSTIC_TEST_SEEDS` (fresh: nothing was chosen on them), and writes into ``OUT``:
``episodes.csv`` (one row per episode, with :func:`training.episodes.motion_metrics`' figures),
``table.md`` (medians per scenario, channel and contender), ``targets.md`` (the shipped scenarios as
shipped: how much of the reference's loss to the channel each contender recovers), ``acoustic.png``
(formation error, progress and course against cycle length, per loss profile) and ``acoustic.json``
(what produced them).

A channel's loss profile is its ``(loss_near, loss_far)`` pair; the grid's channels have no bit rate
(the packet's time on air is folded into the cycle), so that cycles down to 0.5 s fit three slots;
the shipped scenarios' 500 bit/s adds 0.45 s of delay to every packet.

**Formation error alone is no verdict here.** A fleet that holds stale neighbour states brakes (each
AUV sees the others where they were, behind it, and the consensus law pulls it back): it stops, and a
stopped formation is a tidy one. Every table therefore gives the progress ratio and the course change
beside the error, and a contender *keeps the mission* in an episode when it collides with nothing, has
not stalled, made at least :data:`KEPT_PROGRESS` of its cruise's progress and turned at most
:data:`KEPT_COURSE` degrees.
"""

from __future__ import annotations

import csv
import math
from importlib.metadata import version
from pathlib import Path

import numpy as np
from tqdm import tqdm

import auv_env
from auv_env.io import write_json, write_text
from auv_env.threads import for_training
from baselines import ConsensusGyroPolicy
from training.contenders import ScriptedContender, load_contender
from training.episodes import run_episode
from training.protocol import GAIN, HARM_EFFORT, HARM_ERROR
from training.shipping import shipped_models

__all__ = [
    "ACOUSTIC_TEST_SEEDS",
    "CONTENDERS",
    "CYCLES",
    "KEPT_COURSE",
    "KEPT_PROGRESS",
    "LOSSES",
    "SWEEP_SCENARIOS",
    "channel_overrides",
    "kept_mission",
    "predictor_markdown",
    "run_acoustic",
    "select_predictor",
]

#: TDMA cycles of the sweep (s).
CYCLES = (0.5, 1.0, 2.0, 4.0)
#: Loss profiles of the sweep: ``(loss_near, loss_far)`` (at 20 m and at the 200 m maximum range).
LOSSES = {"lossless": (0.0, 0.0), "default": (0.1, 0.5), "heavy": (0.3, 0.9)}
_LOSS_LABELS = {"lossless": "no loss", "default": "10-50% loss", "heavy": "30-90% loss"}
SWEEP_SCENARIOS = ("multi_obstacle_acoustic", "moving_obstacle_acoustic", "random_field_acoustic")
#: The shipped acoustic scenarios, judged as shipped in ``targets.md``.
SHIPPED = (
    "formation_acoustic",
    "multi_obstacle_acoustic",
    "moving_obstacle_acoustic",
    "random_field_acoustic",
)
#: Their counterparts under exact exchange.
PERFECT = {
    "formation_acoustic": "formation",
    "multi_obstacle_acoustic": "multi_obstacle",
    "moving_obstacle_acoustic": "moving_obstacle",
    "random_field_acoustic": "random_field",
}
CONTENDERS = ("reference", "predictor")
#: The acoustic residual's shipped models (one per training seed), flown on the shipped scenarios.
ACOUSTIC_MODELS = Path("training/models/residual_acoustic")
RESIDUAL = "residual_acoustic"
#: Fresh test seeds of the acoustic tables.
ACOUSTIC_TEST_SEEDS = tuple(range(7400, 7420))
#: A contender keeps the mission with at least this progress ratio ...
KEPT_PROGRESS = 0.8
#: ... and a course change of at most this (degrees).
KEPT_COURSE = 10.0
_COLUMNS = ("rms_formation_error", "progress_ratio", "course_change", "collisions", "stalled", "effort")


def channel_overrides(cycle: float, loss: str) -> dict:
    """The ``[communication]`` keys of one channel of the grid."""
    near, far = LOSSES[loss]
    return {"cycle": float(cycle), "bit_rate": 0.0, "loss_near": near, "loss_far": far}


def _scenario(name: str, channel: dict | None):
    """``(scenario, random_field)`` as :func:`~training.episodes.run_episode` takes them: ``name`` with
    ``channel``'s keys (``None``: exchange without a channel, the paper's)."""
    if name.startswith("random_field"):
        comm = dict(auv_env.load_scenario("multi_obstacle_acoustic").raw["communication"])
        field = {"n_auvs": 3}
        if channel is not None:
            field["communication"] = comm | channel
        return "random_field", field
    if channel is None:
        return PERFECT.get(name, name), None
    sets = [f"communication.{k}={v}" for k, v in channel.items()]
    return auv_env.load_scenario(name, sets), None


def kept_mission(row: dict) -> bool:
    """Whether an episode kept its mission (the module docstring)."""
    return (
        row["collisions"] == 0
        and not row["stalled"]
        and row["progress_ratio"] >= KEPT_PROGRESS
        and row["course_change"] <= KEPT_COURSE
    )


def _fly(runs: list[tuple], desc: str, progress: bool) -> list[dict]:
    """Per-episode metrics of ``runs`` ``(row labels, factory, scenario, random_field, seed)``."""
    out = []
    with for_training():
        for labels, factory, scenario, field, seed in tqdm(runs, desc=desc, disable=not progress):
            metrics = run_episode(factory, scenario, seed, field, motion=True)
            out.append({**labels, "seed": seed, **metrics})
    return out


def _where(rows: list[dict], **labels) -> list[dict]:
    """The rows with every one of ``labels``."""
    return [r for r in rows if all(r[k] == v for k, v in labels.items())]


def _median(rows: list[dict], key: str) -> float:
    return float(np.median([r[key] for r in rows])) if rows else math.nan


def run_acoustic(
    out: str | Path = "runs/acoustic", seeds=ACOUSTIC_TEST_SEEDS, progress: bool = True, models=None
) -> dict:
    """The sweep and the shipped scenarios' targets (the module docstring); returns what it wrote.
    ``models``: a folder of shipped residuals (:data:`ACOUSTIC_MODELS`), each training seed's flown on
    the shipped scenarios under the channel and under exact exchange beside the scripted contenders."""
    seeds = [int(s) for s in seeds]
    model_files = [] if models is None else shipped_models(models, example=str(ACOUSTIC_MODELS))
    learned = [load_contender(f"residual:{p}") for p in model_files]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    factories = {spec: load_contender(spec) for spec in CONTENDERS}
    runs = []
    for name in SWEEP_SCENARIOS:
        scenario, field = _scenario(name, None)  # exact exchange: the predictor is the reference there
        labels = {"scenario": name, "cycle": 0.0, "loss": "exact", "contender": "reference"}
        runs += [(labels, factories["reference"], scenario, field, s) for s in seeds]
        for spec in CONTENDERS:
            for cycle in CYCLES:
                for loss in LOSSES:
                    scenario, field = _scenario(name, channel_overrides(cycle, loss))
                    labels = {"scenario": name, "cycle": cycle, "loss": loss, "contender": spec}
                    runs += [(labels, factories[spec], scenario, field, s) for s in seeds]
    rows = _fly(runs, "acoustic sweep", progress)
    shipped_runs = []
    for name in SHIPPED:
        for spec in CONTENDERS:
            for channel, scenario_field in (("exact", _scenario(name, None)), ("shipped", (name, None))):
                labels = {"scenario": name, "channel": channel, "contender": spec, "training_seed": ""}
                shipped_runs += [(labels, factories[spec], *scenario_field, s) for s in seeds]
        for k, factory in enumerate(learned):
            for channel, scenario_field in (("exact", _scenario(name, None)), ("shipped", (name, None))):
                labels = {"scenario": name, "channel": channel, "contender": RESIDUAL, "training_seed": k}
                shipped_runs += [(labels, factory, *scenario_field, s) for s in seeds]
    shipped = _fly(shipped_runs, "acoustic scenarios", progress)
    paths = [
        _write_csv(out / "episodes.csv", rows),
        _write_csv(out / "shipped.csv", shipped),
        write_text(out / "table.md", _table(rows, seeds)),
        write_text(out / "targets.md", _targets(shipped, seeds) + _residual_targets(shipped, len(learned))),
        _figure(rows, out / "acoustic.png"),
    ]
    meta = {
        "command": f"auv-env study acoustic --out {out} --seeds {len(seeds)}"
        + ("" if models is None else f" --models {models}"),
        "seeds": seeds,
        "cycles": list(CYCLES),
        "losses": {k: list(v) for k, v in LOSSES.items()},
        "contenders": list(CONTENDERS) + ([RESIDUAL] if learned else []),
        "models": None if models is None else [str(p) for p in model_files],
        "auv_env": version("auv-env"),
    }
    paths.append(write_json(out / "acoustic.json", meta))
    return {"rows": rows, "shipped": shipped, "paths": paths}


def _write_csv(path: Path, rows: list[dict]) -> Path:
    keys = list(rows[0])
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)
    return path


def _cell(rows: list[dict]) -> str:
    kept = sum(kept_mission(r) for r in rows)
    return (
        f"{_median(rows, 'rms_formation_error'):.3g} | {_median(rows, 'progress_ratio'):.2f} | "
        f"{_median(rows, 'course_change'):.0f} | {sum(r['collisions'] > 0 for r in rows)} | "
        f"{sum(r['stalled'] for r in rows)} | {kept}/{len(rows)}"
    )


def _table(rows: list[dict], seeds) -> str:
    lines = [
        "# The reference under an acoustic channel",
        "",
        f"Medians over {len(seeds)} test seeds ({seeds[0]}-{seeds[-1]}); `auv-env study acoustic`. "
        "Error: RMS formation error (t >= 10 s); progress: the fleet's progress over its cruise's; course: "
        "its final course change (degrees); kept: episodes that kept the mission (no collision, no stall, "
        f"progress >= {KEPT_PROGRESS}, course within {KEPT_COURSE:g} degrees).",
        "",
    ]
    for name in SWEEP_SCENARIOS:
        lines += [
            f"## {name}",
            "",
            "| channel | contender | error | progress | course | collided | stalled | kept |",
        ]
        lines.append("|---|---|---|---|---|---|---|---|")
        lines.append(f"| exact exchange | reference | {_cell(_where(rows, scenario=name, loss='exact'))} |")
        for cycle in CYCLES:
            for loss in LOSSES:
                for spec in CONTENDERS:
                    sel = _where(rows, scenario=name, cycle=cycle, loss=loss, contender=spec)
                    lines.append(f"| {cycle:g} s, {_LOSS_LABELS[loss]} | {spec} | {_cell(sel)} |")
        lines.append("")
    return "\n".join(lines)


def _targets(rows: list[dict], seeds) -> str:
    lines = [
        "# The acoustic scenarios as shipped",
        "",
        f"Medians over {len(seeds)} test seeds ({seeds[0]}-{seeds[-1]}). *Loss to the channel*: the "
        "reference's error under the channel minus its error under exact exchange; *recovered*: the part of "
        "it a contender wins back (the issue's target: the predictor recovers at least half); *x exact*: the "
        "contender's error under the channel over the reference's under exact exchange. Progress and "
        "course say whether the fleet still flew its mission: a stopped fleet has a small error. *Kept*: "
        "episodes that kept the mission under the channel, and under exact exchange (a random field may "
        "turn the fleet by more than the 10 degrees allowed, under exact exchange too).",
        "",
        "| scenario | contender | error, exact | error, channel | x exact | recovered | progress | course | "
        "kept | kept, exact |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in SHIPPED:
        ref = {c: _where(rows, scenario=name, contender="reference", channel=c) for c in ("exact", "shipped")}
        held = _median(ref["shipped"], "rms_formation_error")
        perfect = _median(ref["exact"], "rms_formation_error")
        loss = held - perfect
        for spec in CONTENDERS:
            sel = _where(rows, scenario=name, contender=spec, channel="shipped")
            exact = _where(rows, scenario=name, contender=spec, channel="exact")
            err = _median(sel, "rms_formation_error")
            shown = f"{(held - err) / loss:+.0%}" if loss > 0 else "none to recover"
            lines.append(
                f"| {name} | {spec} | {_median(exact, 'rms_formation_error'):.3g} | {err:.3g} | "
                f"{err / perfect:.3g} | {shown} | {_median(sel, 'progress_ratio'):.2f} | "
                f"{_median(sel, 'course_change'):.0f} | {sum(kept_mission(r) for r in sel)}/{len(sel)} | "
                f"{sum(kept_mission(r) for r in exact)}/{len(exact)} |"
            )
    lines.append("")
    return "\n".join(lines)


def _residual_targets(rows: list[dict], n_models: int) -> str:
    """The residual's targets on the shipped scenarios: per training seed, its medians over the test
    seeds against the predictor's under the channel and the reference's under exact exchange, and the
    verdict on the median over the training seeds of each figure (error ratio, collisions, effort
    ratio; each its own median, as the study's tables give them)."""
    if not n_models:
        return ""
    lines = [
        "",
        "## The acoustic residual",
        "",
        f"Each of the {n_models} training seeds of `{ACOUSTIC_MODELS}`, medians over the test seeds; *x "
        "predictor*: its error under the channel over the predictor's; *x reference*: its error under exact "
        "exchange over the reference's. Target: at least "
        f"{GAIN:.0%} below the predictor with no more collisions or effort under the channel (medians over "
        f"the training seeds), and no harm under exact exchange (error within +{HARM_ERROR - 1:.0%}, effort "
        f"within {HARM_EFFORT:g}x, no more collisions).",
        "",
        "| scenario | channel | per training seed: x predictor (or x reference), collisions, effort | "
        "medians over the seeds | the contender's (predictor or reference) collisions, effort | target |",
        "|---|---|---|---|---|---|",
    ]
    for name in SHIPPED:
        for channel, rival in (("shipped", "predictor"), ("exact", "reference")):
            base = _where(rows, scenario=name, contender=rival, channel=channel)
            b_err, b_eff = _median(base, "rms_formation_error"), _median(base, "effort")
            b_col = sum(r["collisions"] > 0 for r in base)
            cells, ratios, efforts, collisions = [], [], [], []
            for k in range(n_models):
                sel = _where(rows, scenario=name, contender=RESIDUAL, channel=channel, training_seed=k)
                ratios.append(_median(sel, "rms_formation_error") / b_err)
                efforts.append(_median(sel, "effort") / b_eff)
                collisions.append(sum(r["collisions"] > 0 for r in sel))
                cells.append(f"{ratios[-1]:.2f}x, {collisions[-1]}, {efforts[-1]:.2f}x")
            ratio, effort, col = (float(np.median(v)) for v in (ratios, efforts, collisions))
            if channel == "shipped":
                met = ratio <= 1.0 - GAIN and effort <= 1.0 and col <= b_col
            else:
                met = ratio <= HARM_ERROR and effort <= HARM_EFFORT and col <= b_col
            lines.append(
                f"| {name} | {channel} | {'; '.join(cells)} | {ratio:.2f}x, {col:g}, {effort:.2f}x | "
                f"{b_col}, {b_eff:.3g} | {'met' if met else 'missed'} |"
            )
    lines.append("")
    return "\n".join(lines)


def _figure(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("rms_formation_error", "RMS formation error", True),
        ("progress_ratio", "progress ratio", False),
        ("course_change", "course change (degrees)", False),
    )
    fig, axes = plt.subplots(
        len(panels), len(SWEEP_SCENARIOS), figsize=(4.2 * len(SWEEP_SCENARIOS), 9.0), sharex=True,
        squeeze=False, layout="constrained",
    )  # fmt: skip
    colours = {"reference": "tab:blue", "predictor": "tab:orange"}
    styles = {"lossless": ":", "default": "-", "heavy": "--"}
    for c, name in enumerate(SWEEP_SCENARIOS):
        for r, (key, label, log) in enumerate(panels):
            ax = axes[r, c]
            exact = _median(_where(rows, scenario=name, loss="exact"), key)
            ax.axhline(exact, color="grey", lw=1.0, label="exact exchange (reference)")
            for spec in CONTENDERS:
                for loss, style in styles.items():
                    med = [
                        _median(_where(rows, scenario=name, cycle=cy, loss=loss, contender=spec), key)
                        for cy in CYCLES
                    ]
                    ax.plot(
                        CYCLES,
                        med,
                        style,
                        marker="o",
                        ms=3,
                        color=colours[spec],
                        label=f"{spec}, {_LOSS_LABELS[loss]}",
                    )
            if log:
                ax.set_yscale("log")
            ax.set_xscale("log", base=2)
            ax.set_xticks(CYCLES, [f"{x:g}" for x in CYCLES])
            if r == 0:
                ax.set_title(_title(name), fontsize=10)
            if c == 0:
                ax.set_ylabel(label)
            if r == len(panels) - 1:
                ax.set_xlabel("TDMA cycle (s)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle("The paper's controller under an acoustic channel: medians over the test seeds")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _title(name: str) -> str:
    if name.startswith("random_field"):
        return "Random fields over an acoustic modem"
    return auv_env.load_scenario(name).display_title


# ---- the predictor's prediction, chosen on validation seeds ---------------------------------------
class _Predicting:
    """A contender factory: the reference with the given ``predict``."""

    def __init__(self, predict):
        self.predict = predict

    def __call__(self, env):
        contender = ScriptedContender("reference", env.scenario, name=f"predict={self.predict}")
        contender.policy = ConsensusGyroPolicy(env.scenario, predict=self.predict)
        return contender


def select_predictor(seeds, progress: bool = True) -> list[dict]:
    """Each prediction (hold, ``twist``, ``relative``, ``model``) on validation ``seeds`` over the
    sweep's channels on its scenarios: per prediction, the episodes that kept the mission, and the
    median error of those. The choice: the most missions kept, then the lower error."""
    runs = []
    for predict in ("model", "twist", "relative", None):
        factory = _Predicting(predict)
        for name in SWEEP_SCENARIOS:
            for cycle in CYCLES:
                for loss in LOSSES:
                    scenario, field = _scenario(name, channel_overrides(cycle, loss))
                    labels = {"predict": str(predict), "scenario": name, "cycle": cycle, "loss": loss}
                    runs += [(labels, factory, scenario, field, s) for s in seeds]
    return _fly(runs, "select predictor", progress)


def predictor_markdown(rows: list[dict], seeds) -> str:
    """The selection's table and its choice."""
    lines = [
        "# The predictor's prediction, chosen on validation seeds",
        "",
        f"`auv-env study select-predictor --seeds {len(seeds)}` (seeds {seeds[0]}-{seeds[-1]}): each way of "
        "bringing a held neighbour state to now, over the acoustic sweep's channels on its scenarios. Kept: "
        "episodes that kept the mission (training/acoustic.py).",
        "",
        "| prediction | cycle (s) | kept | median error of the kept |",
        "|---|---|---|---|",
    ]
    score = {}
    for predict in ("None", "twist", "relative", "model"):
        sel = [r for r in rows if r["predict"] == predict]
        kept = [r for r in sel if kept_mission(r)]
        score[predict] = (len(kept), -_median(kept, "rms_formation_error") if kept else -math.inf)
        for cycle in CYCLES:
            at = [r for r in sel if r["cycle"] == cycle]
            k = [r for r in at if kept_mission(r)]
            lines.append(
                f"| {predict} | {cycle:g} | {len(k)}/{len(at)} | {_median(k, 'rms_formation_error'):.3g} |"
            )
        error = _median(kept, "rms_formation_error")
        lines.append(f"| **{predict}** | all | **{len(kept)}/{len(sel)}** | {error:.3g} |")
    best = max(("twist", "relative", "model"), key=lambda p: score[p])
    lines += ["", f"Chosen: `{best}` (`baselines.consensus_gyro.PREDICTOR`).", ""]
    return "\n".join(lines)
