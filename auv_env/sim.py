"""Closed-loop simulation: the one world step shared by ``simulate``, the envs and the batched simulator.

``advance(state, wrench, scenario)`` is the physics of one control step: the wrench is saturated at
the vehicle's limits (if it has any), held over ``control_dt`` while RKMK4 takes ``substeps`` steps of
``physics_dt``, and the obstacles move on. ``simulate`` closes the loop with a policy and records a
:class:`Rollout` (the arrays of ``rollout.npz``, design section 11).
"""

from __future__ import annotations

import importlib
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from auv_env.checks import is_integer, is_real
from auv_env.dynamics import VehicleParams, rkmk4_step
from auv_env.jit import element_kernel, kernel
from auv_env.world.registry import load_scenario
from auv_env.world.scenario import Scenario
from auv_env.world.state import FleetState

__all__ = [
    "POLICIES",
    "Rollout",
    "advance",
    "episode_steps",
    "initial_state",
    "make_policy",
    "canonical_policy",
    "perceive",
    "register_policy",
    "saturate",
    "simulate",
]

#: Policy names and their factories: an entry point ``"module:factory"`` (imported only when asked for,
#: so that the simulator never depends on a policy package) or a callable ``factory(scenario)``.
POLICIES: dict[str, object] = {
    "reference": "baselines.consensus_gyro:ConsensusGyroPolicy",
    "zero": "baselines.zero:ZeroPolicy",
}
#: Old names still accepted: ``none`` was ``simulate``'s name for ``zero`` before 0.3, and
#: ``consensus_gyro`` its name for the reference (the paper's controller) before 0.11.
ALIASES = {"none": "zero", "consensus_gyro": "reference"}


def canonical_policy(policy) -> str:
    """The name a policy's outputs carry: a registered name's (aliases resolved), an entry point as
    given, or a policy object's ``name`` attribute (else its class name)."""
    if isinstance(policy, str):
        return ALIASES.get(policy, policy)
    return getattr(policy, "name", type(policy).__name__)


def _entry_point(text: str) -> bool:
    module, sep, factory = text.partition(":")
    return bool(sep and module and factory.isidentifier())


def register_policy(name: str, factory) -> None:
    """Make ``simulate(..., policy=name)`` (and ``auv-env simulate --policy name``) build a policy with
    ``factory(scenario)``: a callable, or an entry point ``"module:factory"`` imported when first used."""
    if not isinstance(name, str) or not name or ":" in name:
        raise ValueError(f"a policy name is a non-empty string without ':', got {name!r}")
    if name in ALIASES:
        raise ValueError(f"{name!r} is an old name of {ALIASES[name]!r}; register another name")
    if isinstance(factory, str):
        if not _entry_point(factory):
            raise ValueError(f"entry point must look like 'module:factory', got {factory!r}")
    elif not callable(factory):
        raise TypeError(f"factory must be callable or a 'module:factory' string, got {factory!r}")
    POLICIES[name] = factory


def make_policy(policy, scenario: Scenario):
    """A policy from a registered name, from an entry point ``"module:factory"`` (called with the
    scenario), or ``policy`` itself if it is already a policy object (callable)."""
    if callable(policy) and not isinstance(policy, str):
        return policy
    if not isinstance(policy, str):
        raise TypeError(f"policy must be a name, a 'module:factory' string or a policy, got {policy!r}")
    factory = POLICIES.get(ALIASES.get(policy, policy))
    if factory is None and _entry_point(policy):
        factory = policy
    if factory is None:
        raise ValueError(
            f"unknown policy {policy!r}; registered: {sorted(POLICIES)}, or an entry point 'module:factory'"
        )
    if isinstance(factory, str):
        module, name = factory.split(":")
        try:
            factory = getattr(importlib.import_module(module), name)
        except (ImportError, AttributeError) as err:
            raise ValueError(f"policy entry point {factory!r} cannot be loaded: {err}") from err
    return factory(scenario)


def episode_steps(scenario: Scenario, max_cycles=None, duration=None) -> int:
    """Control steps in an episode: ``max_cycles``, else ``duration`` (s), else the scenario's duration.

    ``max_cycles`` is an integer >= 1; a duration is a positive whole number of control steps; both
    given must agree. The one check behind ``simulate`` and the envs.
    """
    steps = None
    if max_cycles is not None:
        if not is_integer(max_cycles) or max_cycles < 1:
            raise ValueError(f"max_cycles must be an integer >= 1, got {max_cycles!r}")
        steps = int(max_cycles)
    if duration is None and steps is not None:
        return steps
    seconds = scenario.duration if duration is None else duration
    if not (is_real(seconds) and seconds > 0):
        raise ValueError(f"duration must be a positive number of seconds, got {seconds!r}")
    from auv_env.world.scenario import MAX_STEPS

    if seconds / scenario.control_dt > MAX_STEPS:
        raise ValueError(
            f"duration {seconds} s is {seconds / scenario.control_dt:.3g} control steps of "
            f"{scenario.control_dt} s; at most {MAX_STEPS:,} are supported"
        )
    n = round(seconds / scenario.control_dt)
    if n < 1 or abs(n * scenario.control_dt - seconds) > 1e-9 * max(1.0, seconds):
        raise ValueError(
            f"duration {seconds} s is not a whole number of control steps of {scenario.control_dt} s"
        )
    if steps is not None and steps != n:
        raise ValueError(
            f"max_cycles={steps} and duration={seconds} s ({n} steps of {scenario.control_dt} s) "
            "conflict; give one of them"
        )
    return n


def initial_state(scenario: Scenario) -> FleetState:
    """The scenario's state at ``t = 0``."""
    obs = scenario.obstacles
    return FleetState(
        0.0,
        scenario.initial_pose.copy(),
        scenario.initial_twist.copy(),
        obs.centers.copy(),
        obs.velocities.copy(),
        obs.radii.copy(),
        scenario.disturbance.current.copy(),
    )


def perceive(
    state: FleetState, scenario: Scenario, rng: np.random.Generator | None, normals: np.ndarray | None = None
) -> FleetState:
    """The state as the policies perceive it: with the scenario's sensing noise, drawn from ``rng``
    (``N x 9`` standard normals, after the step's current) or given as ``normals (..., N, 9)``; the true
    state when the scenario has no noise."""
    dist = scenario.disturbance
    if not dist.noisy:
        return state
    if normals is None:
        if rng is None:
            raise ValueError("a scenario with sensing noise needs a random generator (seed)")
        normals = dist.sensing_normals(rng, state.twist.shape[:-1])
    pose, twist = dist.perceive(state.pose, state.twist, normals)
    return state._replace(pose=pose, twist=twist)


@element_kernel
def saturated(x, limit):
    """``x`` clipped to ``[-limit, limit]``: ``np.clip``'s result, NaN included."""
    if x < -limit:
        return -limit
    if x > limit:
        return limit
    return x


@kernel
def _saturate_kernel(wrench, limit, out):
    for a in range(wrench.shape[0]):
        for j in range(6):
            out[a, j] = saturated(wrench[a, j], limit[j])


def saturate(wrench: np.ndarray, vehicle: VehicleParams) -> np.ndarray:
    """The wrench ``(..., 6)`` clipped per axis at the vehicle's limits; unchanged where a limit is
    absent (a new array only when the vehicle has a limit)."""
    if vehicle.max_torque is None and vehicle.max_force is None:
        return np.asarray(wrench, dtype=np.float64)
    w = np.ascontiguousarray(wrench, dtype=np.float64)
    out = np.empty(w.shape)
    _saturate_kernel(w.reshape(-1, 6), vehicle.saturation, out.reshape(-1, 6))
    return out


def advance(
    state: FleetState,
    wrench: np.ndarray,
    scenario: Scenario,
    *,
    rng: np.random.Generator | None = None,
    current_normals: np.ndarray | None = None,
    disturbance=None,
    report_overflow: bool = False,
):
    """The state one control step later, under ``wrench (..., N, 6)`` held over the step.

    The current (``state.current``, inertial) is held over the step too; a Gauss-Markov current then
    takes one step, drawing 3 standard normals from ``rng`` (or taking ``current_normals``, shaped like
    ``state.current``). ``disturbance`` is an optional body wrench
    ``(..., N, 6)``. With ``report_overflow`` returns ``(state, finite)`` instead of raising
    ``FloatingPointError``, ``finite`` a bool per vehicle (a batch of episodes then learns which of them
    blew up).
    """
    dist = scenario.disturbance
    applied = saturate(wrench, scenario.vehicle)
    current = None
    if dist.has_current:
        current = np.repeat(
            np.asarray(state.current, dtype=np.float64)[..., None, :], state.twist.shape[-2], axis=-2
        )
    result = rkmk4_step(
        state.pose,
        state.twist,
        applied,
        scenario.vehicle,
        scenario.physics_dt,
        disturbance=disturbance,
        current=current,
        substeps=scenario.substeps,
        report_overflow=report_overflow,
    )
    dt = scenario.control_dt
    t = (np.round(state.t / dt) + 1) * dt  # whole control steps, without accumulated round-off
    t = float(t) if np.ndim(t) == 0 else t  # a batch of episodes carries one time each
    next_current = state.current
    if dist.current_sigma:
        if current_normals is None:
            if rng is None:
                raise ValueError("a Gauss-Markov current needs a random generator (seed)")
            current_normals = dist.current_normals(rng, np.shape(state.current))
        next_current = dist.next_current(state.current, dt, current_normals)
    new = FleetState(
        t,
        result[0],
        result[1],
        state.obstacle_center + dt * state.obstacle_velocity,
        state.obstacle_velocity,
        state.obstacle_radius,
        next_current,
    )
    return (new, result[2]) if report_overflow else new


@dataclass
class Rollout:
    """A recorded simulation; arrays are indexed by sample ``0 .. T-1`` at ``t = 0, dt, ..., duration``.

    ``wrench[s]`` is the wrench applied after sample ``s`` (the last row repeats the one before, so all
    arrays have length ``T``). ``twin_active``, ``avoiding`` and ``gyro_rate`` are the controller's
    diagnostics at each sample (False / 0 for policies without them).
    """

    scenario: Scenario
    policy: str
    t: np.ndarray
    pose: np.ndarray
    twist: np.ndarray
    wrench: np.ndarray
    obstacle_center: np.ndarray
    obstacle_radius: np.ndarray
    twin_active: np.ndarray
    avoiding: np.ndarray
    gyro_rate: np.ndarray
    extras: dict = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``rollout.npz``."""
        return {
            "t": self.t,
            "pose": self.pose,
            "twist": self.twist,
            "wrench": self.wrench,
            "obstacle_center": self.obstacle_center,
            "obstacle_radius": self.obstacle_radius,
            "twin_active": self.twin_active,
            "avoiding": self.avoiding,
            "gyro_rate": self.gyro_rate,
            "slots": self.scenario.formation.slots,
            "adjacency": self.scenario.formation.adjacency,
            **self.extras,
        }

    def save(self, path: str | Path, provenance: dict | None = None) -> Path:
        """Write ``rollout.npz`` (``path`` is a directory or a file name); ``provenance`` (how the run was
        made, :mod:`auv_env.provenance`) goes in as the JSON string ``provenance``."""
        path = Path(path)
        if path.suffix != ".npz":
            path.mkdir(parents=True, exist_ok=True)
            path = path / "rollout.npz"
        import json

        from auv_env.io import atomic_file

        arrays = self.arrays()
        if provenance is not None:
            arrays["provenance"] = np.array(json.dumps(provenance, sort_keys=True))
        with atomic_file(path) as f:  # a failed write keeps the previous rollout, never a truncated one
            np.savez_compressed(f, **arrays)
        return path


def simulate(
    scenario,
    policy="reference",
    duration: float | None = None,
    *,
    progress: bool = False,
    overrides=(),
    seed: int = 0,
) -> Rollout:
    """Run ``policy`` in closed loop on ``scenario`` for ``duration`` seconds (the scenario's by default).

    Args:
        scenario: a :class:`Scenario`, a built-in name or a path to a TOML file.
        policy: a registered name (``"reference"``, ``"zero"``), an entry point ``"module:factory"``
            (``factory(scenario)`` builds the policy), or a policy object:
            ``policy(state: FleetState) -> wrench (N, 6)``, with an optional ``reset(state)``.
        duration: simulated seconds; a whole number of control steps.
        progress: show a progress bar.
        overrides: ``KEY=VALUE`` scenario overrides.
        seed: seeds the draw of a generated scenario (``random_field``), then the disturbances
            (Gauss-Markov current, sensing noise), from one generator in that order, as the env after
            ``reset(seed=seed)``.
    """
    rng = np.random.default_rng(seed)
    scn = load_scenario(scenario, overrides, rng=rng)
    steps = episode_steps(scn, duration=duration)
    pol = make_policy(policy, scn)
    state = initial_state(scn)
    if hasattr(pol, "reset"):
        pol.reset(state)
    n, k, T = scn.n_auvs, len(scn.obstacles), steps + 1
    t = np.empty(T)
    pose = np.empty((T, n, 4, 4))
    twist = np.empty((T, n, 6))
    wrench = np.empty((T, n, 6))
    centers = np.empty((T, k, 3))
    twin = np.zeros((T, n), dtype=bool)
    avoiding = np.zeros((T, n), dtype=bool)
    rate = np.zeros((T, n))
    bar = None
    if progress:
        from tqdm import tqdm

        from auv_env.dynamics.rigid_body import _advance_range as rkmk4
        from auv_env.jit import on_disk

        if not on_disk(rkmk4):
            print(
                "compiling the kernels to machine code (numba): a first run only, 15-60 s on 2 cores, "
                "cached for later runs; `auv-env precompile` does it ahead ...",
                file=sys.stderr,
                flush=True,
            )
        bar = tqdm(total=steps, desc=f"simulate {scn.name}", unit="step", leave=False)
    for s in range(T):
        t[s], pose[s], twist[s], centers[s] = state.t, state.pose, state.twist, state.obstacle_center
        if s == steps:
            wrench[s] = wrench[s - 1]
            break
        u = np.asarray(pol(perceive(state, scn, rng)), dtype=np.float64)
        if u.shape != (n, 6):
            raise ValueError(f"policy returned a wrench of shape {u.shape}; expected ({n}, 6)")
        wrench[s] = saturate(u, scn.vehicle)
        diag = getattr(pol, "diagnostics", None) or {}
        if diag:
            twin[s], avoiding[s], rate[s] = diag["twin_active"], diag["avoiding"], diag["gyro_rate"]
        state = advance(state, u, scn, rng=rng)
        if bar is not None:
            if s == 0:  # the first step may have compiled: keep it out of the rate
                bar.reset()
            bar.update()
    if bar is not None:
        bar.close()
    # like the wrench, the last sample's diagnostics repeat the one before
    twin[-1], avoiding[-1], rate[-1] = twin[-2], avoiding[-2], rate[-2]
    name = canonical_policy(policy if isinstance(policy, str) else pol)
    return Rollout(
        scn, name, t, pose, twist, wrench, centers, scn.obstacles.radii.copy(), twin, avoiding, rate
    )
