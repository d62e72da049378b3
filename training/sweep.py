"""Sweeps: training configurations x seeds as Ray Tune trials, each trained then evaluated on
validation seeds, gathered into one table that names the best model of each configuration.

``auv-env sweep --config SWEEP.toml [--address HOST:PORT] [--resume]`` reads:

    name = "residual_beta"            # the sweep's name
    base = "residual.toml"            # a training config (relative to this file); default: the defaults
    seeds = [0, 1]                    # training seeds: every configuration runs once per seed
    out = "runs/sweep/residual_beta"  # the table, the figure and one directory per trial

    [set]                             # keys every trial overrides (as train's --set)
    total_timesteps = 100_000

    [grid]                            # every combination of these lists is a configuration
    beta = [0.2, 0.4]
    "ppo.learning_rate" = [1e-4, 3e-4]  # (or a [grid.ppo] table)
    # instead of [grid], a list: [[configs]] tables, one configuration each

    [validation]                      # how a trial is scored, and so which seed is "best"
    scenarios = ["multi_obstacle_disturbed"]
    seeds = [5000, 5001, 5002, 5003]  # evaluation seeds (env.reset(seed=...))
    metric = "rms_formation_error"    # any of training.protocol.METRICS, or relative_rms_formation_error
                                      # (the mean over scenarios of RMS / the reference's RMS)
    select = "final"                  # or "checkpoint": every checkpoint and the final model are
                                      # scored, the trial keeps the one with the fewest collisions, then
                                      # the best metric

    [resources]
    cpus_per_trial = 1                # numba's and torch's threads in a trial, and Ray's CPU request
    max_concurrent = 0                # trials at once (0: as many as the cluster's CPUs hold)
    max_failures = 1                  # retries of a trial whose worker dies or that raises

Every trial writes into ``OUT/trials/NAME/`` (its model, checkpoints, TensorBoard logs and
``result.json``) and is idempotent: a trial whose ``result.json`` exists returns it, one with a
checkpoint continues from it (exactly, as ``auv-env train --resume``). So ``--resume`` re-submits the
sweep and only the unfinished trials do work, and Tune's retry of a trial whose worker died continues
from that trial's last checkpoint. ``OUT`` belongs to one sweep: a different sweep there is refused.
"""

from __future__ import annotations

import copy
import csv
import json
import math
import os
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from tqdm import tqdm

from auv_env.io import DirectoryLock, atomic_file, write_json, write_text
from training.distributed import connect, worker_threads
from training.evaluate import evaluate
from training.model_file import read_metadata
from training.protocol import METRICS, PROGRESS_KEPT
from training.run_files import RunFiles
from training.sweep_config import RELATIVE, Sweep, Trial, load_sweep
from training.train import train

# Ray is an optional extra (pip install -e ".[ray]"): only the functions that run trials import it.

__all__ = ["RELATIVE", "Sweep", "Trial", "choose_candidate", "load_sweep", "run_sweep", "run_trial"]

#: Whether a larger value of an evaluation metric is better (chooses the best seed).
HIGHER_IS_BETTER = {"min_clearance": True}
SWEEP_FILE = "sweep.json"


# ---- one trial (runs on a Ray worker) -----------------------------------------------------------


def run_trial(spec: dict) -> dict:
    """Train ``spec["config"]`` (or continue it from its checkpoint), evaluate the model on the
    validation seeds and write ``result.json``; a trial that already has one returns it."""
    config = spec["config"]
    directory = Path(config["out"])
    done = directory / "result.json"
    if done.is_file():
        return json.loads(done.read_text())
    directory.mkdir(parents=True, exist_ok=True)
    attempts_file = directory / "attempts"
    attempts = int(attempts_file.read_text()) + 1 if attempts_file.is_file() else 1
    write_text(attempts_file, f"{attempts}\n")
    write_text(directory / "worker.pid", f"{os.getpid()}\n")
    files = RunFiles(directory, config["name"])
    with worker_threads(spec["cpus"]) as threads:
        if files.latest_checkpoint() is not None:
            model = train(resume=files.target, progress=False)
        else:
            model = train(copy.deepcopy(config), progress=False, overwrite=True)
        # the run's wall time over every attempt that led to the model, as the model records it (the
        # time of this attempt alone would make a resumed trial look fast)
        meta = read_metadata(model)
        kind = "residual" if config["mode"] == "residual" else "ppo"
        if config.get("shield"):  # trained with the shield in the loop: it flies with it
            kind = f"shielded:{kind}"
        candidates = [model]
        if spec.get("select") == "checkpoint":
            candidates = [*files.checkpoint_models(), model]
        # the baseline (the reference unless the sweep names another) on the same episodes: the
        # relative error's denominator, and the progress a candidate must keep (a residual that slows
        # its fleet down flies a cheap formation)
        baseline = spec.get("baseline", "reference")
        reference = _by_scenario(
            evaluate([baseline], spec["scenarios"], spec["seeds"], progress=False, motion=True)
        )
        scored = []
        for candidate in candidates:
            rows = evaluate(
                [f"{kind}:{candidate}"], spec["scenarios"], spec["seeds"], progress=False, motion=True
            )
            validation = _by_scenario(rows)
            for scenario, values in validation.items():
                if spec["metric"] == RELATIVE:
                    values[RELATIVE] = (
                        values["rms_formation_error"] / reference[scenario]["rms_formation_error"]
                    )
                values["progress_kept"] = _progress_kept(values, reference[scenario])
            collisions = sum(v["collisions"] for v in validation.values())
            lost = sum(v["progress_kept"] < PROGRESS_KEPT for v in validation.values())
            scored.append(
                (
                    collisions,
                    lost,
                    _ranked(_mean(validation, spec["metric"]), spec["metric"]),
                    candidate,
                    validation,
                )
            )
        collisions, lost, _, chosen, validation = choose_candidate(scored)
    result = {
        "trial": spec["trial"],
        "status": "ok",
        "attempts": attempts,
        "node": _node(),
        "threads": threads,
        "model": str(chosen),
        "final_model": str(model),
        "train_seconds": float(meta["train_seconds"]),
        "timesteps_per_second": float(meta["timesteps_per_second"]),
        "validation": validation,
        "candidates": {
            str(c[3]): {"collisions": c[0], "progress_lost": c[1], "score": _mean(c[4], spec["metric"])}
            for c in scored
        },
    }
    write_json(done, result)
    return result


def choose_candidate(scored: list[tuple]):
    """The kept candidate of ``(collisions, scenarios that lost progress, ranked metric, model,
    validation)`` tuples: fewest validation collisions, then fewest scenarios where the fleet kept less
    than :data:`~training.protocol.PROGRESS_KEPT` of the reference's progress, then the best metric;
    the earliest on a tie."""
    return min(scored, key=lambda c: c[:3])


def _progress_kept(values: dict, reference: dict) -> float:
    """The candidate's mean progress ratio over the reference's (1 where the reference made none)."""
    ref = reference["progress_ratio"]
    return float(values["progress_ratio"] / ref) if ref > 0 else 1.0


def _by_scenario(rows: list[dict]) -> dict:
    return {r["scenario"]: {k: v for k, v in r.items() if k not in ("scenario", "policy")} for r in rows}


def _mean(validation: dict, metric: str) -> float:
    values = [v[metric] for v in validation.values()]
    return float(np.mean(values)) if values else math.nan


def _ranked(value: float, metric: str) -> float:
    """A value where lower is better."""
    return -value if HIGHER_IS_BETTER.get(metric, False) else value


def _node() -> str:
    """The Ray node this process runs on ("" outside Ray)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    except ImportError:
        return ""


def _trainable(params: dict) -> None:
    """Ray Tune's function trainable: one trial, reported once."""
    from ray import tune

    result = run_trial(params["trial"])
    metric = params["trial"]["metric"]
    tune.report({f"validation_{metric}": _score(result, metric), "attempts": result["attempts"]})


def _score(result: dict, metric: str) -> float:
    """The trial's validation value: the metric's mean over the validation scenarios."""
    return _mean(result["validation"], metric)


# ---- the sweep (runs on the driver) -------------------------------------------------------------


def _claim(sweep: Sweep, resume: bool, write: bool = True) -> None:
    """``OUT`` is this sweep's: a fresh directory, or (with ``resume``) one that holds this very sweep.
    With ``write``, a fresh directory records the sweep."""
    record = sweep.out / SWEEP_FILE
    if record.is_file():
        before = json.loads(record.read_text())
        now = json.loads(json.dumps(sweep.identity()))
        if before != now:
            raise ValueError(
                f"{sweep.out} holds another sweep ({before.get('name')!r}, {len(before.get('trials', []))} "
                "trials, or other settings); choose another out, or delete it"
            )
        if not resume:
            raise ValueError(f"{sweep.out} holds this sweep already: pass --resume to finish it")
        return
    if resume:
        raise ValueError(f"{sweep.out}: no sweep to resume there (no {SWEEP_FILE})")
    if sweep.out.exists() and any(p.name != f".{sweep.name}.lock" for p in sweep.out.iterdir()):
        raise ValueError(f"{sweep.out} exists and is not a sweep's directory; choose another out")
    if write:
        write_json(record, sweep.identity())


def _progress(total: int):
    from ray import tune  # Ray is an optional extra: a sweep file is checked without it

    class Progress(tune.Callback):
        """Trials done out of all, with the running, retried and failed counts."""

        def __init__(self) -> None:
            self.bar = tqdm(total=total, unit="trial", desc="sweep")
            self.running: set = set()
            self.retried = self.failed = 0

        def _show(self) -> None:
            self.bar.set_postfix(running=len(self.running), retried=self.retried, failed=self.failed)

        def on_trial_start(self, iteration, trials, trial, **info):
            self.running.add(trial.trial_id)
            self._show()

        def on_trial_recover(self, iteration, trials, trial, **info):
            self.retried += 1
            self._show()

        def on_trial_complete(self, iteration, trials, trial, **info):
            self.running.discard(trial.trial_id)
            self.bar.update(1)
            self._show()

        def on_trial_error(self, iteration, trials, trial, **info):
            self.running.discard(trial.trial_id)
            self.failed += 1
            self.bar.update(1)
            self._show()

        def on_experiment_end(self, trials, **info):
            self.bar.close()

    return Progress()


def run_sweep(sweep: Sweep, address: str | None = None, resume: bool = False, progress: bool = True) -> dict:
    """Run the sweep's trials on Ray (in-process here, or the cluster at ``address``) and write its
    table; returns ``{"rows", "best", "paths", "seconds"}``."""
    _claim(sweep, resume, write=False)  # refuse before the lock creates anything
    with DirectoryLock(sweep.out, "sweep", sweep.name):
        _claim(sweep, resume)
        where = connect(address)
        start = time.perf_counter()
        errors = _fit(sweep, progress)
        seconds = time.perf_counter() - start
        rows = _rows(sweep, errors)
        best = _best(sweep, rows)
        paths = _write(sweep, rows, best, seconds, where)
    return {"rows": rows, "best": best, "paths": paths, "seconds": seconds}


def _fit(sweep: Sweep, progress: bool) -> dict[str, str]:
    """Run the trials as one Tune experiment; returns the errors of the trials that failed."""
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")  # with verbose=0: no banner, no status tables
    from ray import tune

    specs = [
        {
            "trial": t.name,
            "config": t.config,
            "scenarios": sweep.scenarios,
            "seeds": sweep.validation_seeds,
            "metric": sweep.metric,
            "select": sweep.select,
            "baseline": sweep.baseline,
            "cpus": sweep.cpus_per_trial,
        }
        for t in sweep.trials
    ]
    storage = sweep.out / "ray"
    attempt = 1 + sum(1 for p in storage.glob("run-*")) if storage.is_dir() else 1
    tuner = tune.Tuner(
        tune.with_resources(_trainable, {"cpu": sweep.cpus_per_trial}),
        param_space={"trial": tune.grid_search(specs)},
        tune_config=tune.TuneConfig(
            max_concurrent_trials=sweep.max_concurrent or None,
            trial_name_creator=_trial_name,
            trial_dirname_creator=_trial_name,
        ),
        run_config=tune.RunConfig(
            name=f"run-{attempt}",
            storage_path=str(storage),
            failure_config=tune.FailureConfig(max_failures=sweep.max_failures),
            verbose=0,
            callbacks=[_progress(len(specs))] if progress else None,
        ),
    )
    results = tuner.fit()
    errors = {}
    for result in results:
        if result.error is not None:
            errors[result.config["trial"]["trial"]] = _one_line(result.error)
    return errors


def _trial_name(trial) -> str:
    return trial.config["trial"]["trial"]


def _one_line(error: BaseException) -> str:
    cause = getattr(error, "cause", None) or error
    text = f"{type(cause).__name__}: {cause}".strip().splitlines()
    return text[-1] if text else type(cause).__name__


def _rows(sweep: Sweep, errors: dict) -> list[dict]:
    """One row per trial, in the sweep's order; a trial without a result is charged as failed."""
    rows = []
    for t in sweep.trials:
        row = {"trial": t.name, "configuration": t.label, **{k: t.overrides.get(k, "") for k in sweep.keys}}
        row["seed"] = t.seed
        done = Path(t.config["out"]) / "result.json"
        attempts = Path(t.config["out"]) / "attempts"
        result = json.loads(done.read_text()) if done.is_file() else None
        if result is None:
            row["status"] = "failed" if t.name in errors else "not finished"
            row["attempts"] = int(attempts.read_text()) if attempts.is_file() else 0
            row["score"] = math.nan
            row["error"] = errors.get(t.name, "")
            row["model"] = ""
        else:
            row["status"] = "ok"
            row["attempts"] = result["attempts"]
            row["score"] = _score(result, sweep.metric)
            row["error"] = ""
            row["model"] = result["model"]
            row["node"] = result["node"]
            row["train_seconds"] = result["train_seconds"]
            row["timesteps_per_second"] = result["timesteps_per_second"]
        for scenario in sweep.scenarios:
            values = (result or {}).get("validation", {}).get(scenario, {})
            for m in (*METRICS, RELATIVE) if sweep.metric == RELATIVE else METRICS:
                row[f"{Path(scenario).stem}:{m}"] = values.get(m, math.nan)
        rows.append(row)
    return rows


def _best(sweep: Sweep, rows: list[dict]) -> dict:
    """Per configuration: its seeds' scores and the best finished trial (failed seeds stay counted)."""
    higher = HIGHER_IS_BETTER.get(sweep.metric, False)
    best = {}
    for label in dict.fromkeys(r["configuration"] for r in rows):
        mine = [r for r in rows if r["configuration"] == label]
        ok = [r for r in mine if r["status"] == "ok" and math.isfinite(r["score"])]
        entry = {"seeds": len(mine), "finished": len(ok), "failed": len(mine) - len(ok)}
        if ok:
            pick = (max if higher else min)(ok, key=lambda r: r["score"])
            entry.update(
                median=float(np.median([r["score"] for r in ok])),
                best_trial=pick["trial"],
                best_seed=pick["seed"],
                best_score=pick["score"],
                model=pick["model"],
            )
        best[label] = entry
    return best


def _write(sweep: Sweep, rows, best, seconds: float, where: str) -> list[Path]:
    out = sweep.out
    columns = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_file(out / "results.csv", "w") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    write_json(out / "best.json", best)
    metric = sweep.metric
    lines = [
        f"# Sweep {sweep.name}",
        "",
        f"{len(rows)} trials on {where}, {seconds:.0f} s. Validation: {metric} "
        f"(mean over {', '.join(Path(s).stem for s in sweep.scenarios)}; "
        f"{'higher' if HIGHER_IS_BETTER.get(metric) else 'lower'} is better), "
        f"{len(sweep.validation_seeds)} seeds each.",
        "",
        f"| trial | configuration | seed | status | attempts | {metric} | train (s) | node | model |",
        "|---|---|---:|---|---:|---:|---:|---|---|",
    ]
    for r in rows:
        status = r["status"] + (f" ({r['error']})" if r["error"] else "")
        train = f"{r['train_seconds']:.0f}" if "train_seconds" in r else ""
        lines.append(
            f"| {r['trial']} | {r['configuration']} | {r['seed']} | {status} | {r['attempts']} | "
            f"{r['score']:.4g} | {train} | {r.get('node', '')[:8]} | {r['model']} |"
        )
    lines += [
        "",
        "## Per configuration",
        "",
        f"| configuration | finished / seeds | median {metric} | best seed | best model |",
        "|---|---:|---:|---:|---|",
    ]
    for label, b in best.items():
        median = f"{b['median']:.4g}" if "median" in b else "n/a"
        lines.append(
            f"| {label} | {b['finished']} / {b['seeds']} | {median} | {b.get('best_seed', '')} | "
            f"{b.get('model', 'none finished')} |"
        )
    write_text(out / "results.md", "\n".join(lines) + "\n")
    fig = _figure(sweep, rows)
    with atomic_file(out / "sweep.png") as f:
        fig.savefig(f, format="png", dpi=110)
    return [out / "results.csv", out / "results.md", out / "best.json", out / "sweep.png"]


def _figure(sweep: Sweep, rows: list[dict]):
    """Each configuration's validation scores, one dot per seed and a bar at the median; a failed
    seed is a red cross at the panel's edge, so it cannot hide."""
    labels = list(dict.fromkeys(r["configuration"] for r in rows))
    fig = Figure(figsize=(6.4, 0.9 + 0.42 * len(labels)), layout="constrained")
    ax = fig.subplots()
    finite = [r["score"] for r in rows if math.isfinite(r["score"])]
    edge = max(finite) * 1.05 if finite else 1.0
    marked = False
    for y, label in enumerate(labels):
        scores = np.array([r["score"] for r in rows if r["configuration"] == label], dtype=float)
        ok = np.isfinite(scores)
        if ok.any():
            ax.barh(y, np.median(scores[ok]), color="C0", alpha=0.3)
            ax.plot(scores[ok], np.full(ok.sum(), y), "o", color="C0")
        if (~ok).any():
            ax.plot(np.full((~ok).sum(), edge), np.full((~ok).sum(), y), "x", color="C3", markersize=9,
                    label=None if marked else "failed seed")  # fmt: skip
            marked = True
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel(f"validation {sweep.metric} (dots: seeds; bar: median)")
    ax.set_title(f"sweep {sweep.name}", fontsize=10)
    if marked:
        ax.legend(fontsize=8, loc="lower right")
    return fig
