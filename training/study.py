"""The residual study: every contender on every test scenario and test seed (and, for a learned one,
every training seed), summarised the way the RL-evaluation literature asks (Agarwal et al. 2021,
"Deep RL at the edge of the statistical precipice") and checked against the study's targets.

``auv-env study [--out docs/study] [--test-seeds N] [--workers N | --address HOST:PORT]`` runs the
episodes of :mod:`training.protocol` from the shipped models and writes into ``OUT``:

* ``episodes.csv``: one row per (contender, training seed, scenario, test seed): the per-episode
  figures of :func:`auv_env.metrics.episode_metrics` (failures charged) and the fleet's progress ratio
  (:func:`training.episodes.motion_metrics`);
* ``overview.md``: per scenario, each contender's IQM ratio to the reference and its collisions;
* ``summary.csv`` / ``table.md``: per scenario and contender, the interquartile mean (IQM) of each
  figure with its 95% stratified-bootstrap interval over all (training seed, test seed) runs, the IQM
  of the paired ratio to the reference on the same test seed, and per training seed the change of
  the mean against the reference's mean;
* ``targets.md``: each target of the study, met or not, with its numbers;
* ``intervals.png`` (IQM of the paired ratio, with its interval, per scenario), ``profiles.png``
  (performance profiles of that ratio, per scenario group), ``seeds.png`` (every training seed's change
  against the reference, per scenario);
* ``study.json``: what produced it (seeds, models and their SHA-256, library versions).

``--episodes CSV`` redoes the summary, the targets and the figures from an ``episodes.csv`` without
running an episode.

This module plans and runs the study; its parts live by job: :mod:`training.episodes` runs the episodes
(every contender through one interface, :mod:`training.contender`), :mod:`training.statistics` computes
the IQMs, intervals, profiles and targets, :mod:`training.report` writes the tables and figures,
:mod:`training.shipping` copies a sweep's chosen models (``auv-env study ship``),
:mod:`training.filter_selection` chooses the filter's noise (``select-filter``) and
:mod:`training.ablation` tabulates the ablation sweeps (``ablation``).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path

from auv_env.io import write_json, write_text
from training.episodes import run_episodes
from training.protocol import SCENARIOS, TEST_SEEDS
from training.report import (
    figures,
    overview_markdown,
    read_episodes,
    table_markdown,
    targets_markdown,
    write_episodes,
    write_summary,
)
from training.shipping import sha256
from training.statistics import BOOTSTRAP_SEED, REPS, analyse, targets

__all__ = ["CONTENDERS", "ContenderSet", "plan", "run_jobs", "run_study"]

MODELS = Path(__file__).resolve().parent / "models"


@dataclass(frozen=True)
class ContenderSet:
    """A contender of the study: ``kind`` ``reference`` / ``filtered`` / ``apf`` (scripted: one run
    per test seed) or ``residual`` / ``ppo`` with one model per training seed,
    ``DIRECTORY/seed{k}.zip``; each runs from its spec (:meth:`policy_spec`) like any other contender."""

    name: str
    kind: str
    directory: Path | None = None
    label: str = ""

    def models(self) -> list[tuple[int, Path | None]]:
        """``(training seed, model path)`` pairs; ``(0, None)`` for a scripted policy."""
        if self.directory is None:
            return [(0, None)]
        found = sorted(
            (int(p.stem.removeprefix("seed")), p)
            for p in Path(self.directory).glob("seed*.zip")
            if p.stem.removeprefix("seed").isdigit()
        )
        if not found:
            raise ValueError(
                f"{self.name}: no models {self.directory}/seed*.zip (see training/models/README.md)"
            )
        return found

    def policy_spec(self, model: Path | None) -> str:
        """The contender spec (:mod:`training.contender`) of one of its models."""
        return self.kind if model is None else f"{self.kind}:{model}"


CONTENDERS = (
    ContenderSet("reference", "reference", label="the paper's controller"),
    ContenderSet("filtered", "filtered", label="reference on the Kalman filter's estimate"),
    ContenderSet("apf", "apf", label="artificial potential field (not in the default run)"),
    ContenderSet("plain_field", "ppo", MODELS / "plain_field", "plain PPO (no base policy)"),
    ContenderSet("residual", "residual", MODELS / "residual", "residual, first design"),
    ContenderSet("residual_robust", "residual", MODELS / "residual_robust", "residual, robust design"),
)


def plan(contenders, scenarios, test_seeds) -> list[dict]:
    """The episodes to run, in table order."""
    jobs = []
    for scenario in scenarios:
        for c in contenders:
            for training_seed, model in c.models():
                for seed in test_seeds:
                    jobs.append(
                        {
                            "contender": c.name,
                            "training_seed": training_seed,
                            "policy": c.policy_spec(model),
                            "scenario": scenario.name,
                            "test_seed": int(seed),
                            "_test": scenario,
                        }
                    )
    return jobs


def run_jobs(jobs: list[dict], workers: int = 0, address: str | None = None, progress: bool = True):
    """Every job's per-episode figures, serially here or on Ray workers (identical either way)."""
    items = [(j["policy"], j["_test"].scenario, j["test_seed"], j["_test"].random_field) for j in jobs]
    return run_episodes(items, workers=workers, address=address, progress=progress, desc="study", motion=True)


def run_study(
    out: str | Path = "docs/study",
    *,
    contenders=CONTENDERS,
    scenarios=SCENARIOS,
    test_seeds=TEST_SEEDS,
    learned: str | tuple[str, ...] = "residual_robust",
    episodes_csv: str | Path | None = None,
    workers: int = 0,
    address: str | None = None,
    progress: bool = True,
) -> dict:
    """Run (or, with ``episodes_csv``, re-read) the study and write everything into ``out``; the targets
    are judged for ``learned``, one contender's name or several (a section each in ``targets.md``; each
    verdict names its ``contender``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if episodes_csv is not None:
        episodes = read_episodes(Path(episodes_csv))
        identity = None
    else:
        jobs = plan(contenders, scenarios, test_seeds)
        results = run_jobs(jobs, workers=workers, address=address, progress=progress)
        episodes = write_episodes(jobs, results, out / "episodes.csv")
        identity = _identity(contenders, scenarios, test_seeds)
    summary = analyse(episodes, scenarios)
    judged = (learned,) if isinstance(learned, str) else tuple(learned)
    sections = {name: targets(summary, name) for name in judged}
    verdicts = [{**v, "contender": name} for name, rows in sections.items() for v in rows]
    write_summary(summary, out / "summary.csv")
    write_text(out / "table.md", table_markdown(summary))
    write_text(out / "overview.md", overview_markdown(summary))
    write_text(out / "targets.md", "\n".join(targets_markdown(rows, name) for name, rows in sections.items()))
    written = figures(episodes, summary, out)
    if identity is not None:
        write_json(out / "study.json", identity)
    return {"summary": summary, "targets": verdicts, "paths": written}


def _identity(contenders, scenarios, test_seeds) -> dict:
    return {
        "test_seeds": [int(s) for s in test_seeds],
        "scenarios": [
            {"name": s.name, "scenario": s.scenario, "group": s.group, "random_field": s.random_field}
            for s in scenarios
        ],
        "contenders": [
            {
                "name": c.name,
                "kind": c.kind,
                "models": {
                    str(k): {
                        "path": str(p.relative_to(MODELS.parent.parent))
                        if p.is_relative_to(MODELS.parent.parent)
                        else str(p),
                        "sha256": sha256(p),
                    }
                    for k, p in c.models()
                    if p
                },
            }
            for c in contenders
        ],
        "bootstrap": {"reps": REPS, "seed": BOOTSTRAP_SEED},
        "versions": {p: version(p) for p in ("auv-env", "scipy", "stable-baselines3", "torch", "numpy")},
    }
