"""The paper's claims against artificial potential fields, tested (design section 16).

``auv-env claims [--out docs/claims] [--seeds N]`` runs the reference, the potential-field baseline
(``apf``), the filtered reference and the shipped residual on

* the traps (``trap_sphere``, ``trap_concave``, ``trap_graze``, ``trap_crossing``): exactly as
  registered (still water, perfect sensing: one run says all, so each contender runs once there) and
  with the disturbed scenarios' sensing noise (every seed another run);
* the density sweep: ``random_field`` with 0, 5, 10, ... spheres in its 40 m corridor, continued in
  steps of 10 until every contender fails every episode (or :data:`MAX_DENSITY`);

on the test seeds :data:`CLAIM_SEEDS` (fresh: the study's 7100-7119 chose nothing here either, but a
table of its own keeps its own seeds), and writes into ``OUT``: ``episodes.csv`` (one row per episode,
with the motion figures of :func:`training.episodes.motion_metrics`), ``table.md`` (per scenario and
contender: success, collisions, stalls, RMS formation error, time to formation, least clearance and
effort, IQMs with stratified-bootstrap 95% intervals as in the study), ``verdicts.md`` (where the
gyroscopic method wins, ties or loses against the potential field), ``traps.png``, ``density.png``,
``point_agent.png`` and ``claims.json`` (what produced it).

**Success** is an episode without a collision, without a stall (the fleet's centroid below 5% of its
initial speed for more than 10 s, or ending behind its start), that got somewhere (its centroid
covered at least :data:`REACH_FRACTION` of the distance its initial velocity would have, along that
direction: every claims scenario is in still water, where cruising covers it all), and whose formation
has re-formed: its formation error over the last 10 s below :data:`REFORMED_TOLERANCE`.

``auv-env claims select-apf`` chooses the potential field's gains on validation seeds
(:func:`select_apf`; the choice on record is ``docs/claims/apf_selection.md``).
"""

from __future__ import annotations

import itertools
import json
import math
import os
from dataclasses import dataclass, field
from importlib.metadata import version
from pathlib import Path

import numpy as np
from scipy import stats
from tqdm import tqdm

from auv_env.io import write_json, write_text
from auv_env.world.registry import GENERATED, load_scenario
from auv_env.world.scenario import ScenarioError
from baselines.potential_field import APF_GAINS, PotentialFieldGains
from training.contenders import ContenderFactory, load_contender
from training.episodes import FINAL_WINDOW, STALL_FRACTION, STALL_TIME, run_episode, run_episodes
from training.protocol import VALIDATION_SEEDS
from training.report import fmt
from training.statistics import bootstrap_iqm

__all__ = [
    "APF_GRID",
    "CLAIM_SEEDS",
    "CONTENDERS",
    "REACH_FRACTION",
    "REFORMED_TOLERANCE",
    "TRAPS",
    "ClaimScenario",
    "run_claims",
    "select_apf",
]

#: The claims' test seeds (the study's are 7100-7119, its validation seeds 5000-5015).
CLAIM_SEEDS = tuple(range(7200, 7220))
#: The contenders, by table name: (spec, training seeds' models or None).
MODELS = Path(__file__).resolve().parent / "models"
CONTENDERS = ("reference", "apf", "filtered", "residual_robust")
#: The traps (``auv-env scenarios``).
TRAPS = ("trap_sphere", "trap_concave", "trap_graze", "trap_crossing")
#: The sensing noise of the noisy traps: the disturbed scenarios' sensors (m, m/s, rad/s).
SENSING_NOISE = (
    "disturbance.position_noise=0.05",
    "disturbance.velocity_noise=0.02",
    "disturbance.angular_rate_noise=0.005",
)
#: Spheres in the random field's corridor: the sweep's first densities, then steps of 10 up to the max.
DENSITIES = (0, 5, 10, 15, 20)
DENSITY_STEP = 10
MAX_DENSITY = 60
#: The formation has re-formed when its error (design section 10's sum over pairs) averaged over the
#: last 10 s is below this: 10x the noise floor of the reference in ``formation_disturbed``.
REFORMED_TOLERANCE = 0.5
#: The fraction of the cruise distance a successful fleet covers (a fleet held in front of an obstacle
#: until the end covers well under half of it).
REACH_FRACTION = 0.75
#: The potential field's grid (:func:`select_apf`): Khatib's eta (m^4/s^2) and rho_0 (m), the target's
#: gain (1/s).
APF_GRID = {"eta": (0.125, 0.5, 2.0, 8.0), "influence": (1.5, 3.0, 5.0), "goal_gain": (0.05, 0.1, 0.2, 0.5)}
#: Where the grid is scored: scenarios in which a potential field is expected to work, none of the
#: traps (they are the test).
APF_SCENARIOS = ("multi_obstacle", "multi_obstacle_disturbed", "random_field", "random_field_disturbed")


@dataclass(frozen=True)
class ClaimScenario:
    """A row group of the claims table: ``scenario`` a registered name with ``overrides``, or a
    generated family with ``random_field`` arguments; ``seeds`` how many test seeds it needs (1 for a
    deterministic one); ``density`` the spheres per corridor of a density row."""

    name: str
    scenario: str
    group: str
    overrides: tuple = ()
    random_field: dict = field(default_factory=dict)
    deterministic: bool = False
    density: int | None = None

    def source(self):
        """What the episode runner takes: the name, or the scenario with its overrides applied."""
        return load_scenario(self.scenario, self.overrides) if self.overrides else self.scenario


#: The group of the traps as registered (deterministic).
EXACT = "trap, exact"


def trap_scenarios() -> list[ClaimScenario]:
    exact = [ClaimScenario(t, t, EXACT, deterministic=True) for t in TRAPS]
    noisy = [ClaimScenario(f"{t} + noise", t, "trap, sensing noise", SENSING_NOISE) for t in TRAPS]
    return exact + noisy


def density_scenario(n: int) -> ClaimScenario:
    return ClaimScenario(
        f"random_field, {n} spheres", "random_field", "density", random_field={"n_obstacles": n}, density=n
    )


def contender_specs(names=CONTENDERS) -> list[tuple[str, int, str]]:
    """``(table name, training seed, spec)``: one per scripted contender, one per shipped model."""
    out = []
    for name in names:
        if name in ("reference", "apf", "filtered"):
            out.append((name, 0, name))
            continue
        directory = MODELS / name
        models = sorted(directory.glob("seed*.zip"))
        if not models:
            raise ValueError(f"{name}: no models {directory}/seed*.zip")
        out += [(name, int(p.stem.removeprefix("seed")), f"residual:{p}") for p in models]
    return out


def _episodes_of(scenarios, contenders, seeds) -> list[dict]:
    jobs = []
    for scn in scenarios:
        for name, training_seed, spec in contenders:
            for seed in seeds[:1] if scn.deterministic else seeds:
                jobs.append(
                    {"contender": name, "training_seed": training_seed, "policy": spec, "scenario": scn.name,
                     "group": scn.group, "density": scn.density, "deterministic": scn.deterministic,
                     "test_seed": int(seed), "_scn": scn}
                )  # fmt: skip
    return jobs


def _run(jobs, workers, address, progress, desc) -> list[dict]:
    if not jobs:
        return []
    items = [(j["policy"], j["_scn"].source(), j["test_seed"], j["_scn"].random_field or None) for j in jobs]
    results = run_episodes(items, workers=workers, address=address, progress=progress, desc=desc, motion=True)
    rows = []
    for job, result in zip(jobs, results, strict=True):
        row = {k: v for k, v in job.items() if not k.startswith("_")}
        row.update(result)
        row["reached"] = int(result["progress_ratio"] >= REACH_FRACTION)
        row["success"] = int(
            not result["collisions"]
            and not result["stalled"]
            and row["reached"]
            and result["final_formation_error"] < REFORMED_TOLERANCE
        )
        rows.append(row)
    return rows


def run_claims(
    out: str | Path = "docs/claims",
    *,
    seeds=CLAIM_SEEDS,
    contenders=CONTENDERS,
    densities=DENSITIES,
    max_density: int = MAX_DENSITY,
    workers: int = 0,
    address: str | None = None,
    progress: bool = True,
    episodes_csv: str | Path | None = None,
) -> dict:
    """Run the claims' episodes and write the table, verdicts and figures into ``out`` (or, with
    ``episodes_csv``, redo them from a run's ``episodes.csv`` without running an episode).

    Each finished group of episodes (the traps, then each density) is kept in ``out/claims.partial.jsonl``
    as it ends, so a run that is stopped or fails resumes where it was (same seeds, contenders and gains;
    another run starts that file afresh) and loses at most the group under way; the file goes once the
    outputs are written. The density sweep ends where every contender failed every episode, at
    ``max_density``, or at the first density whose fields the random-field sampler cannot place for
    every seed (recorded as ``sampler_limit`` in ``claims.json``)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    specs = contender_specs(contenders)
    identity = {"seeds": [int(k) for k in seeds], "contenders": specs, "apf_gains": APF_GAINS._asdict()}
    if episodes_csv is not None:
        rows = read_episodes(episodes_csv)
        summary = summarise(rows)
        return {"rows": rows, "summary": summary, "paths": _write_outputs(out, rows, summary, seeds)}
    done = _Progress(out / "claims.partial.jsonl", identity)
    rows = done.get("traps") or done.add(
        "traps",
        _run(_episodes_of(trap_scenarios(), specs, seeds), workers, address, progress, "claims: traps"),
    )
    n, limit = None, None
    for n in _densities(densities, max_density):
        level = done.get(f"density {n}")
        if level is None:
            limit = _undrawable(n, seeds)
            if limit is not None:
                break
            level = done.add(f"density {n}", _run(_episodes_of([density_scenario(n)], specs, seeds), workers,
                                                   address, progress, f"claims: {n} spheres"))  # fmt: skip
        rows += level
        if n >= max(densities) and not any(r["success"] for r in level):
            break  # every contender failed every episode: the sweep has found its end
    summary = summarise(rows)
    _write_episodes(rows, out / "episodes.csv")
    paths = _write_outputs(out, rows, summary, seeds)
    write_json(
        out / "claims.json",
        {
            **identity,
            "densities": sorted({r["density"] for r in rows if r["density"] is not None}),
            "sampler_limit": limit,
            "success": {
                "reformed_tolerance": REFORMED_TOLERANCE,
                "stall_fraction": STALL_FRACTION,
                "stall_time": STALL_TIME,
                "reach_fraction": REACH_FRACTION,
            },  # fmt: skip
            "versions": {p: version(p) for p in ("numpy", "scipy", "stable-baselines3", "torch")},
        },
    )
    done.finish()
    return {"rows": rows, "summary": summary, "paths": paths, "sampler_limit": limit}


def _write_outputs(out: Path, rows: list[dict], summary: list[dict], seeds) -> list[Path]:
    write_text(out / "table.md", table_markdown(summary, seeds))
    write_text(out / "verdicts.md", verdicts_markdown(summary))
    from training.claims_figures import density_figure, point_agent_figure, traps_figure

    return [traps_figure(out / "traps.png"), density_figure(summary, out / "density.png"),
            point_agent_figure(out / "point_agent.png")]  # fmt: skip


#: ``episodes.csv``'s columns that are not numbers.
TEXT_COLUMNS = ("contender", "policy", "scenario", "group")


def read_episodes(path: str | Path) -> list[dict]:
    """The rows of a claims run's ``episodes.csv``, typed as the run made them."""
    import csv

    with open(path, newline="") as f:
        raw = list(csv.DictReader(f))
    rows = []
    for r in raw:
        row = {}
        for key, value in r.items():
            if key in TEXT_COLUMNS:
                row[key] = value
            elif value in ("", "None"):
                row[key] = None
            elif value in ("True", "False"):
                row[key] = value == "True"
            else:
                number = float(value)
                row[key] = int(number) if number.is_integer() and key not in FIGURES else number
        rows.append(row)
    return rows


def _undrawable(n: int, seeds) -> dict | None:
    """``None`` if the random field with ``n`` spheres can be drawn for every seed, else what failed."""
    for seed in seeds:
        try:
            GENERATED["random_field"].draw(
                np.random.default_rng(int(seed)), GENERATED["random_field"].arguments({"n_obstacles": n})
            )
        except ScenarioError as err:
            return {"density": n, "seed": int(seed), "error": str(err)}
    return None


class _Progress:
    """The groups of episodes a claims run has finished, kept in a JSON-lines file beside its outputs
    (its first line the run's identity)."""

    def __init__(self, path: Path, identity: dict) -> None:
        self.path, self.groups = path, {}
        lines = path.read_text().splitlines() if path.is_file() else []
        if lines and json.loads(lines[0]) == identity:
            for line in lines[1:]:
                try:
                    group = json.loads(line)
                except json.JSONDecodeError:  # the line a kill cut short: that group runs again
                    break
                self.groups[group["name"]] = group["rows"]
        else:
            write_text(path, json.dumps(identity) + "\n")

    def get(self, name: str) -> list[dict] | None:
        return self.groups.get(name)

    def add(self, name: str, rows: list[dict]) -> list[dict]:
        with open(self.path, "a") as f:
            f.write(json.dumps({"name": name, "rows": rows}) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.groups[name] = rows
        return rows

    def finish(self) -> None:
        self.path.unlink(missing_ok=True)


def _densities(first, max_density):
    yield from first
    n = max(first)
    while n + DENSITY_STEP <= max_density:
        n += DENSITY_STEP
        yield n


# ---- the table ----------------------------------------------------------------------------------------
FIGURES = ("rms_formation_error", "time_to_formation", "min_clearance", "effort")


def summarise(rows: list[dict]) -> list[dict]:
    """Per (scenario, contender): runs, successes, collisions, stalls, and the IQM [95% CI] of each of
    :data:`FIGURES` (the study's statistics: a stratified bootstrap over training seeds' runs)."""
    out = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        mine = [r for r in rows if r["scenario"] == scenario]
        for contender in dict.fromkeys(r["contender"] for r in mine):
            runs = [r for r in mine if r["contender"] == contender]
            row = {"scenario": scenario, "group": runs[0]["group"], "density": runs[0]["density"],
                   "deterministic": bool(runs[0].get("deterministic", runs[0]["group"] == EXACT)),
                   "contender": contender,
                   "runs": len(runs)}  # fmt: skip
            for key in ("success", "collisions", "stalled", "reached"):
                row[key] = int(sum(bool(r[key]) for r in runs))
            for key in FIGURES:
                values = np.array([r[key] for r in runs], dtype=np.float64)
                values = values[np.isfinite(values)]
                iqm, (low, high) = bootstrap_iqm(values) if values.size else (math.nan, (math.nan, math.nan))
                row[key], row[key + "_low"], row[key + "_high"] = iqm, low, high
            out.append(row)
    return out


def table_markdown(summary: list[dict], seeds) -> str:
    lines = [
        f"Test seeds {seeds[0]}-{seeds[-1]} (exact traps: one run, they are deterministic); the residual's "
        "runs are its 5 shipped training seeds x the test seeds. Success: no collision, no stall, the "
        f"formation re-formed (error over the last {FINAL_WINDOW:g} s below {REFORMED_TOLERANCE:g}). "
        "IQM [95% stratified-bootstrap CI]. Made by `auv-env claims`.",
        "",
        "| scenario | contender | success | collisions | stalled | got there | RMS formation error "
        "| time to formation (s) | least clearance (m) | effort (kN^2 s) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        cells = [f"{fmt(r[k])} [{fmt(r[k + '_low'])}, {fmt(r[k + '_high'])}]" for k in FIGURES]
        lines.append(
            f"| {r['scenario']} | {r['contender']} | {r['success']}/{r['runs']} | {r['collisions']} | "
            f"{r['stalled']} | {r['reached']} | " + " | ".join(cells) + " |"
        )
    return "\n".join(lines) + "\n"


def verdict(reference: dict, apf: dict) -> str:
    """``wins`` / ``loses`` if the success counts differ by Fisher's exact test at 5%, else ``ties``
    (then the paired figures decide nothing: a tie is a tie)."""
    table = [[reference["success"], reference["runs"] - reference["success"]],
             [apf["success"], apf["runs"] - apf["success"]]]  # fmt: skip
    if reference.get("deterministic"):  # an exact trap: one run each says all, the outcome is the verdict
        diff = reference["success"] - apf["success"]
        return "wins" if diff > 0 else "loses" if diff < 0 else "ties"
    p = stats.fisher_exact(table).pvalue
    if p >= 0.05:
        return "ties"
    return "wins" if reference["success"] > apf["success"] else "loses"


def verdicts_markdown(summary: list[dict]) -> str:
    lines = [
        "The gyroscopic reference against the potential field, by success (Fisher's exact test at 5%; "
        "the exact traps are one deterministic run each).",
        "",
        "| scenario | reference success | apf success | gyroscopic method | reference collisions | apf "
        "collisions | apf stalls | apf got there |",
        "|---|---|---|---|---|---|---|---|",
    ]
    by = {(r["scenario"], r["contender"]): r for r in summary}
    for scenario in dict.fromkeys(r["scenario"] for r in summary):
        ref, apf = by.get((scenario, "reference")), by.get((scenario, "apf"))
        if ref is None or apf is None:
            continue
        lines.append(
            f"| {scenario} | {ref['success']}/{ref['runs']} | {apf['success']}/{apf['runs']} | "
            f"{verdict(ref, apf)} | {ref['collisions']} | {apf['collisions']} | {apf['stalled']} | "
            f"{apf['reached']}/{apf['runs']} |"
        )
    return "\n".join(lines) + "\n"


def _write_episodes(rows: list[dict], path: Path) -> None:
    import csv
    import io

    buffer = io.StringIO()
    columns = list(rows[0])
    writer = csv.DictWriter(buffer, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    write_text(path, buffer.getvalue())


# ---- choosing the potential field's gains ------------------------------------------------------------
def select_apf(seeds=None, scenarios=APF_SCENARIOS, grid=APF_GRID, progress: bool = True) -> list[dict]:
    """Every combination of ``grid`` for ``apf`` on the validation ``seeds``: rows with its collisions,
    stalls and mean RMS error relative to the reference's over ``scenarios``, best first (fewest
    collisions, then stalls, then the lowest error). As the filter's noise is chosen: a fair baseline,
    not a strawman."""
    seeds = VALIDATION_SEEDS[:8] if seeds is None else seeds
    reference = load_contender("reference")
    ref = {
        s: np.mean([run_episode(reference, s, k)["rms_formation_error"] for k in seeds]) for s in scenarios
    }
    combos = list(itertools.product(*grid.values()))
    bar = tqdm(total=len(combos), unit="setting", desc="apf settings") if progress else None
    rows = []
    for combo in combos:
        settings = dict(zip(grid, combo, strict=True))
        gains = APF_GAINS._replace(**settings)
        apf = ContenderFactory("apf", "apf", apf_gains=PotentialFieldGains(*gains))
        runs = {s: [run_episode(apf, s, k, motion=True) for k in seeds] for s in scenarios}
        ratio = np.mean([np.mean([r["rms_formation_error"] for r in runs[s]]) / ref[s] for s in scenarios])
        rows.append({
            **settings,
            "collisions": int(sum(r["collisions"] for s in scenarios for r in runs[s])),
            "stalled": int(sum(r["stalled"] for s in scenarios for r in runs[s])),
            "relative_error": float(ratio),
        })  # fmt: skip
        if bar is not None:
            bar.update()
    if bar is not None:
        bar.close()
    return sorted(rows, key=lambda r: (r["collisions"], r["stalled"], r["relative_error"]))


def apf_markdown(rows: list[dict], seeds) -> str:
    lines = [
        f"The potential field's gains on validation seeds {seeds[0]}-{seeds[-1]} of "
        f"{', '.join(APF_SCENARIOS)}: collisions, stalls, and the mean RMS formation error relative to "
        "the reference's; best first "
        "(`auv-env claims select-apf`). The first row is `baselines/potential_field.py`'s `APF_GAINS`.",
        "",
        "| eta (m^4/s^2) | influence rho_0 (m) | goal gain (1/s) | collisions | stalls | relative error |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['eta']:g} | {r['influence']:g} | {r['goal_gain']:g} | {r['collisions']} | "
            f"{r['stalled']} | {r['relative_error']:.3f} |"
        )
    return "\n".join(lines) + "\n"
