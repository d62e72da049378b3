"""The figures of ``auv-env claims`` (:mod:`training.claims`): the traps flown by the gyroscopic
reference and by the potential field, the density sweep, and the paper's point agent beside the same
agent under a potential field alone. Needs no torch: the traps and the point agent are scripted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from auv_env.sim import simulate
from baselines.point_agent import Disc, simulate_point_agent
from training.report import _save

__all__ = ["density_figure", "point_agent_figure", "traps_figure"]

TITLES = {
    "trap_sphere": "a sphere dead ahead",
    "trap_concave": "a concave wall (U)",
    "trap_graze": "a slot beside a sphere",
    "trap_crossing": "two AUVs, one sphere",
}
POLICIES = {"reference": "gyroscopic reference", "apf": "potential field"}
COLORS = {"reference": "tab:blue", "apf": "tab:red", "filtered": "tab:green", "residual_robust": "tab:purple"}
LABELS = {**POLICIES, "filtered": "filtered reference", "residual_robust": "residual (robust)"}


def traps_figure(path: Path, traps=tuple(TITLES)) -> Path:
    """Per trap: the paths in the horizontal plane of both policies, and the fleet centroid's speed."""
    fig = Figure(figsize=(11, 2.9 * len(traps)), layout="constrained")
    axes = fig.subplots(len(traps), 3, squeeze=False, width_ratios=[1, 1, 0.8])
    for row, trap in enumerate(traps):
        for col, policy in enumerate(POLICIES):
            r = simulate(trap, policy)
            ax = axes[row, col]
            x = r.pose[:, :, :3, 3]
            centers, radii = r.obstacle_center[0], r.obstacle_radius
            at_depth = np.abs(centers[:, 2] - x[0, :, 2].mean()) < radii  # spheres cut by the fleet's plane
            for c, rad in zip(centers[at_depth], radii[at_depth], strict=True):
                ax.add_patch(Circle(c[:2], rad, color="0.6", alpha=0.6, lw=0))
            for i in range(x.shape[1]):
                ax.plot(x[:, i, 0], x[:, i, 1], lw=1.2, label=f"AUV {i + 1}")
                ax.plot(x[-1, i, 0], x[-1, i, 1], "o", ms=3, color=ax.lines[-1].get_color())
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_title(f"{TITLES[trap]}: {POLICIES[policy]}", fontsize=9)
            ax.set_xlabel("x (m)", fontsize=8)
            ax.set_ylabel("y (m)", fontsize=8)
            ax.tick_params(labelsize=7)
            speed = np.linalg.norm(
                np.einsum("tnij,tnj->tni", r.pose[..., :3, :3], r.twist[..., 3:]).mean(1), axis=1
            )
            axes[row, 2].plot(r.t, speed, color=COLORS[policy], label=POLICIES[policy])
        axes[row, 0].legend(fontsize=6, loc="lower left")
        ax = axes[row, 2]
        ax.axhline(0.05 * 2 / 3, color="0.4", lw=0.8, ls=":", label="stall: 5% of cruise")
        ax.set_title("fleet centroid's speed", fontsize=9)
        ax.set_xlabel("time (s)", fontsize=8)
        ax.set_ylabel("speed (m/s)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6)
    return _save(fig, path)


def density_figure(summary: list[dict], path: Path) -> Path:
    """Success and RMS formation error against the spheres per corridor, per contender."""
    rows = [r for r in summary if r["density"] is not None]
    fig = Figure(figsize=(10, 3.6), layout="constrained")
    ok, err = fig.subplots(1, 2)
    for contender in dict.fromkeys(r["contender"] for r in rows):
        mine = sorted((r for r in rows if r["contender"] == contender), key=lambda r: r["density"])
        n = np.array([r["density"] for r in mine])
        rate = np.array([r["success"] / r["runs"] for r in mine])
        runs = np.array([r["runs"] for r in mine])
        band = 1.96 * np.sqrt(np.maximum(rate * (1 - rate), 1e-12) / runs)  # binomial standard error
        color, label = COLORS.get(contender), LABELS.get(contender, contender)
        style = "o--" if contender == "filtered" else "o-"  # it lies on the reference where nothing is noisy
        ok.plot(n, rate, style, color=color, label=label, ms=3)
        ok.fill_between(n, np.clip(rate - band, 0, 1), np.clip(rate + band, 0, 1), color=color, alpha=0.12)
        e = np.array([r["rms_formation_error"] for r in mine])
        lo = np.array([r["rms_formation_error_low"] for r in mine])
        hi = np.array([r["rms_formation_error_high"] for r in mine])
        err.plot(n, e, style, color=color, label=label, ms=3)
        err.fill_between(n, lo, hi, color=color, alpha=0.12)
    ok.set_ylim(-0.03, 1.03)
    ok.set_ylabel("success rate (95% binomial band)", fontsize=8)
    err.set_yscale("log")
    err.set_ylabel("RMS formation error, IQM (95% CI)", fontsize=8)
    for ax in (ok, err):
        ax.set_xlabel("spheres in the 40 m corridor", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=7)
    fig.suptitle("Random fields of rising density", fontsize=10)
    return _save(fig, path)


def point_agent_figure(path: Path) -> Path:
    """The paper's point agent (sec. 4.1) with each avoidance law: a disc on the line to the target
    (the local minimum), and a target beside the disc (goal inaccessibility)."""
    cases = (
        ("a disc on the way", [0.0, 0.0], [10.0, 0.0], Disc((5.0, 0.0), 1.0)),
        ("a target beside the disc", [0.0, 0.5], [5.0, 1.3], Disc((5.0, 0.0), 1.0)),
    )
    laws = {"gyroscopic": "tab:blue", "potential": "tab:red", "corrected": "tab:orange"}
    names = {"gyroscopic": "gyroscopic (paper)", "potential": "potential field (Khatib)",
             "corrected": "distance-corrected field"}  # fmt: skip
    fig = Figure(figsize=(10, 3.4), layout="constrained")
    axes = fig.subplots(1, len(cases))
    for ax, (title, q0, target, disc) in zip(axes, cases, strict=True):
        ax.add_patch(Circle(disc.center, disc.radius, color="0.6", alpha=0.6, lw=0))
        for law, color in laws.items():
            r = simulate_point_agent(q0, [0.0, 0.0], target, disc, avoidance=law, duration=40.0)
            miss = np.linalg.norm(r.q[-1] - target)
            ax.plot(r.q[:, 0], r.q[:, 1], color=color, label=f"{names[law]}: ends {miss:.2f} m from target")
            ax.plot(*r.q[-1], "o", color=color, ms=4)
        ax.plot(*target, "k*", ms=9, label="target")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("q1 (m)", fontsize=8)
        ax.set_ylabel("q2 (m)", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="upper left")
    fig.suptitle("The paper's point agent after 40 s, by avoidance law", fontsize=10)
    return _save(fig, path)
