"""Shipping: the models a finished study sweep chose, one per training seed, copied into a models
directory (``training/models/NAME``) with the record of how each was chosen (``auv-env study ship``).
"""

from __future__ import annotations

import csv
import hashlib
import json
import shutil
from pathlib import Path

from auv_env.io import write_json, write_text
from training.checkpoint import read_metadata, write_summary

__all__ = ["sha256", "ship", "shipped_models"]


def sha256(path: Path) -> str:
    """The file's SHA-256, as ``selection.json`` and ``study.json`` record it."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def shipped_models(folder: str | Path, example: str = "training/models/residual_fleet") -> list[Path]:
    """The shipped seeds' models of a folder that :func:`ship` wrote (``selection.json``'s list, in seed
    order); a folder without ``selection.json`` is a ``ValueError`` that names it (and ``example``)."""
    folder = Path(folder)
    selection = folder / "selection.json"
    if not selection.is_file():
        raise ValueError(
            f"{folder} holds no selection.json: give a folder that auv-env study ship wrote ({example})"
        )
    listed = json.loads(selection.read_text())["seeds"]
    return [folder / s["model"] for s in sorted(listed, key=lambda s: s["seed"])]


def ship(sweep_out: str | Path, models: str | Path) -> list[dict]:
    """Copy every seed's chosen model of a finished one-configuration study sweep to
    ``models/seed{k}.zip`` (with its ``.toml`` summary) and write ``models/selection.json`` and
    ``selection.md``: per seed, the validation figures of every candidate and the one kept, and the
    training cost of the whole run (wall time, timesteps/s). A seed that did not finish is an error:
    a shipped configuration has every seed or none."""
    sweep_out, models = Path(sweep_out), Path(models)
    results = sweep_out / "results.csv"
    if not results.is_file():
        raise ValueError(f"{sweep_out}: no results.csv; run the sweep first (auv-env sweep --config ...)")
    with open(results, newline="") as f:
        rows = list(csv.DictReader(f))
    if len({r["configuration"] for r in rows}) != 1:
        raise ValueError(f"{sweep_out} holds several configurations; a study sweep trains one")
    unfinished = [r["trial"] for r in rows if r["status"] != "ok"]
    if unfinished:
        raise ValueError(f"{sweep_out}: trials {unfinished} did not finish; resume the sweep (--resume)")
    models.mkdir(parents=True, exist_ok=True)
    for old in models.glob("seed*.*"):
        old.unlink()
    shipped = []
    for r in rows:
        result = json.loads((sweep_out / "trials" / r["trial"] / "result.json").read_text())
        chosen, final = Path(result["model"]), Path(result["final_model"])
        meta, final_meta = read_metadata(chosen), read_metadata(final)
        target = models / f"seed{int(r['seed'])}.zip"
        shutil.copyfile(chosen, target)
        write_summary(target, meta)
        shipped.append(
            {
                "seed": int(r["seed"]),
                "model": target.name,
                "timesteps": int(meta["timesteps"]),
                "run_timesteps": int(final_meta["timesteps"]),
                "run_train_seconds": float(final_meta["train_seconds"]),
                "run_timesteps_per_second": float(final_meta["timesteps_per_second"]),
                "validation": result["validation"],
                "candidates": {
                    str(read_metadata(Path(c))["timesteps"]): v for c, v in result["candidates"].items()
                },
                "sha256": sha256(target),
            }
        )
    identity = sweep_out / "sweep.json"
    validation = json.loads(identity.read_text()).get("validation", {}) if identity.is_file() else {}
    baseline = validation.get("baseline", "reference")  # what the candidates were scored against
    write_json(models / "selection.json", {"sweep": sweep_out.name, "baseline": baseline, "seeds": shipped})
    lines = [
        "| seed | kept (timesteps) | each candidate (timesteps): validation collision rate summed over the "
        f"scenarios / [scenarios where the fleet lost progress /] error relative to the {baseline}'s | run: "
        "wall time, timesteps/s |",
        "|---:|---:|---|---|",
    ]
    for s in shipped:
        cands = ", ".join(
            f"{k}: {v['collisions']:g} / "
            + (f"{v['progress_lost']} / " if "progress_lost" in v else "")
            + f"{v['score']:.3g}"
            for k, v in s["candidates"].items()
        )
        lines.append(
            f"| {s['seed']} | {s['timesteps']:,} | {cands} | {s['run_train_seconds']:.0f} s, "
            f"{s['run_timesteps_per_second']:,.0f} |"
        )
    write_text(models / "selection.md", "\n".join(lines) + "\n")
    return shipped
