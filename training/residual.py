"""Residual RL on top of the paper's controller (after Silver et al. 2018, "Residual policy learning").

``ResidualVecEnv`` wraps :class:`~training.vec_env.AUVFormationVecEnv`. Every step, a base policy (the
reference :class:`~baselines.ConsensusGyroPolicy`, or it behind the :class:`~baselines.state_filter.
KalmanStateFilter`; batched over the episodes, each on what it perceives) proposes a normalised action
``b`` for every AUV; the learner's action is a residual ``r`` in ``[-1, 1]^6`` and the applied action is
``clip(b + delta(r), -1, 1)``. The learner only ever sees and stores ``r``. With ``r = 0`` the fleet
flies exactly the base policy (tested against ``auv_env.simulate``).

How a model reads and acts is a :class:`ResidualSpec`, stored with the model, and
:class:`ResidualAdapter` applies it; training and evaluation go through the same adapter:

* ``units = "normalised"``: ``delta = beta r`` in the env's normalised action (a fraction of the
  vehicle's wrench limit); the base enters the observation as ``b``.
* ``units = "acceleration"``: ``delta = M (beta r) / scale``, a body acceleration of at most ``beta``
  (rad/s^2 and m/s^2) through the controller's generalised inertia ``M``; the base enters the
  observation as the acceleration ``M^-1 (b scale)`` it asks for. Both sides are in physical units, so
  one model serves vehicles with and without thrust limits (whose normalised scales differ 20-30x).
* ``history = k``: the model sees its last ``k`` frames (observation and base), the newest first; an
  episode's first frame fills the stack. Lets a memoryless network average noise over time.
* ``gate``: where the residual may act; elsewhere the base acts alone, exactly. ``"none"``: everywhere;
  ``"avoidance"``: on an AUV whose controller flies a virtual twin (from meeting an obstacle until the
  twin retires); ``"obstacles"``: on every AUV of a fleet while any of its AUVs senses an obstacle (in
  its observation's sensing range) or flies a twin. The frame then carries the gate (1 or 0) as one
  more entry. Where the paper's law is right (open water, steady formation) a learned correction can
  only do harm; measured in docs/residual-rl.md.
* ``neutral``: the residual cannot change the formation's consensus velocity, which the paper's law
  keeps through every avoidance (the virtual twin) and which is the fleet's course: it applies no
  torque; an AUV flying a twin (avoiding) takes its force as it is; the other AUVs, the members of the
  consensus, take theirs less their inertial mean (each rotated with its perceived attitude), so the
  residual only moves force between them. Without it a residual turned its fleet for good, up to 99
  degrees and 35 m below the plane of the paper's scenario (docs/shield.md): the consensus
  holds no absolute attitude or heading, so a turned formation flies on turned, and a force given to
  one member and not taken from another moves the consensus itself. The mean is applied before the
  action is clipped to the limits (where that clip binds, the clipped part remains). It is
  centralised, as the paper's all-to-all exchange already is.
* ``obs_mean`` / ``obs_std``: a fixed per-entry normalisation of a frame, measured once on the base
  policy's own rollouts before training (:meth:`ResidualVecEnv.calibrate`).

``plain=True`` drops the base (applied action ``= r``, no ``b`` in the observation) so the same command
line trains plain PPO for comparison.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import gymnasium
import numpy as np

from auv_env.env.observation import unpack_observation
from baselines import ConsensusGyroPolicy
from baselines.consensus_gyro import PREDICTOR, ControllerMemory
from baselines.state_filter import FilteredPolicy, FilterMemory, KalmanStateFilter
from training.vec_env import AUVFormationVecEnv, InProcessVecEnv

__all__ = [
    "BASES", "UNITS", "History", "ResidualAdapter", "ResidualSpec", "ResidualVecEnv", "consensus_neutral",
]  # fmt: skip

UNITS = ("normalised", "acceleration")
BASES = ("reference", "filtered", "predictor")
GATES = ("none", "avoidance", "obstacles")
#: The process noise (m^2/s^3, rad^2/s^3) of a residual's filtered base unless its spec says otherwise:
#: what the shipped residuals were trained with, from a first grid on formation_disturbed's validation
#: seeds 5000-5003. The ``filtered`` baseline uses the validated defaults of ``baselines.state_filter``.
RESIDUAL_FILTER_NOISE = (0.1, 1e-5)
#: a normalised frame entry is clipped to this many standard deviations
CLIP_SIGMAS = 10.0


@dataclass(frozen=True)
class ResidualSpec:
    """How a model's input is built and its output applied (stored in the model's metadata)."""

    beta: float = 0.5
    units: str = "normalised"
    base: str = "reference"
    history: int = 1
    gate: str = "none"
    filter_noise: tuple = RESIDUAL_FILTER_NOISE
    plain: bool = False
    neutral: bool = False
    obs_mean: tuple | None = None
    obs_std: tuple | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.beta, (int, float)) and np.isfinite(self.beta) and self.beta > 0):
            raise ValueError(f"beta must be a positive number, got {self.beta!r}")
        if self.units not in UNITS:
            raise ValueError(f"units must be one of {UNITS}, got {self.units!r}")
        if self.base not in BASES:
            raise ValueError(f"base must be one of {BASES}, got {self.base!r}")
        if self.gate not in GATES:
            raise ValueError(f"gate must be one of {GATES}, got {self.gate!r}")
        if not (isinstance(self.history, int) and not isinstance(self.history, bool) and self.history >= 1):
            raise ValueError(f"history must be an integer >= 1, got {self.history!r}")
        if not isinstance(self.neutral, bool):
            raise ValueError(f"neutral must be true or false, got {self.neutral!r}")
        if self.neutral and self.plain:
            raise ValueError("neutral applies to a residual: plain RL has no base to keep the fleet's course")
        noise = self.filter_noise
        if not (
            len(noise) == 2 and all(isinstance(v, (int, float)) and np.isfinite(v) and v > 0 for v in noise)
        ):
            raise ValueError(f"filter_noise must be two positive numbers, got {noise!r}")
        if (self.obs_mean is None) != (self.obs_std is None):
            raise ValueError("obs_mean and obs_std come together")

    def to_metadata(self) -> dict:
        out = asdict(self)
        for k in ("obs_mean", "obs_std"):
            out[k] = None if out[k] is None else [float(v) for v in out[k]]
        out["filter_noise"] = [float(v) for v in self.filter_noise]
        return out

    @classmethod
    def from_metadata(cls, meta: dict) -> ResidualSpec:
        """The spec of a model's metadata (its ``residual`` table). A model without one is refused,
        not read as a default spec: how it reads its input and scales its output would be a guess."""
        stored = meta.get("residual")
        if not isinstance(stored, dict):
            raise ValueError(
                "no 'residual' table (the spec every model written since 0.5 carries: inputs, scale, "
                "base); retrain it, or restore its auv_env.json"
            )
        stored = dict(stored)
        for k in ("obs_mean", "obs_std"):
            stored[k] = None if stored.get(k) is None else tuple(stored[k])
        stored["filter_noise"] = tuple(stored.get("filter_noise", RESIDUAL_FILTER_NOISE))
        return cls(**stored)


class History:
    """The last ``k`` frames of ``rows`` environments, newest first, flattened: ``(rows, k * F)``."""

    def __init__(self, k: int) -> None:
        self.k = int(k)
        self.frames: np.ndarray | None = None

    def start(self, frames: np.ndarray) -> np.ndarray:
        """Every row starts: its first frame fills the stack."""
        self.frames = np.repeat(frames[:, None], self.k, axis=1)
        return self.stacked()

    def push(self, frames: np.ndarray) -> np.ndarray:
        self.frames = np.concatenate([frames[:, None], self.frames[:, :-1]], axis=1)
        return self.stacked()

    def peek(self, rows, frames: np.ndarray) -> np.ndarray:
        """What pushing ``frames`` onto ``rows`` would give, without pushing (a terminal observation)."""
        return np.concatenate([frames[:, None], self.frames[rows, :-1]], axis=1).reshape(len(rows), -1)

    def restart(self, rows, frames: np.ndarray) -> np.ndarray:
        """``rows`` start again from ``frames``; returns their stacks ``(len(rows), k * F)``."""
        self.frames[rows] = frames[:, None]
        return self.frames[rows].reshape(len(rows), -1)

    def stacked(self) -> np.ndarray:
        return self.frames.reshape(self.frames.shape[0], -1).copy()


class ResidualAdapter:
    """A :class:`ResidualSpec` bound to a scenario and the env's action scale.

    Frames, actions and base memories are arrays over rows: ``(E, N, ...)`` for the batch, ``E = 1`` in
    evaluation, so the two share every line.
    """

    def __init__(self, spec: ResidualSpec, scenario, action_scale: np.ndarray, layout=None) -> None:
        if spec.gate == "obstacles" and layout is None:
            raise ValueError("gate = 'obstacles' reads the observation: give its layout")
        self.spec = spec
        self.layout = layout
        self.scenario = scenario
        self.scale = np.asarray(action_scale, dtype=np.float64)
        # what each AUV's controller believes of its vehicle (one per AUV: a fleet may mix vehicles);
        # a residual knows no better. (N, 6, 6), applied row by row over (..., N, 6) arrays.
        models = scenario.controller_models
        self._inertia = np.array([m.generalised_inertia for m in models], dtype=np.float64)
        self._inertia_inv = np.array([m.generalised_inertia_inv for m in models], dtype=np.float64)
        self.n = scenario.n_auvs
        if spec.plain:
            self.policy = None
        else:
            reference = ConsensusGyroPolicy(scenario, predict=PREDICTOR if spec.base == "predictor" else None)
            self.policy = (
                FilteredPolicy(reference, self._filter(scenario)) if spec.base == "filtered" else reference
            )

    def _filter(self, scenario) -> KalmanStateFilter:
        q, q_w = self.spec.filter_noise
        return KalmanStateFilter.for_scenario(scenario, acceleration_noise=q, angular_acceleration_noise=q_w)

    # ---- the base policy --------------------------------------------------------------------------
    def initial_memory(self, episodes: int):
        controller = ControllerMemory.initial(self.n, episodes)
        if self.spec.base == "filtered":
            return controller, FilterMemory.initial((episodes, self.n))
        return controller

    def restarted(self, memory, episodes):
        if self.spec.base == "filtered":
            return memory[0].restarted(episodes), memory[1].restarted(episodes)
        return memory.restarted(episodes)

    def memory_rows(self, memory, episodes):
        if self.spec.base == "filtered":
            return ControllerMemory(*(a[episodes] for a in memory[0])), FilterMemory(
                *(a[episodes] for a in memory[1])
            )
        return ControllerMemory(*(a[episodes] for a in memory))

    def base_actions(self, states, memory, views=None):
        """``(normalised base action (E, N, 6), next memory)`` from perceived ``states`` (``(E, ...)``)
        and, under a channel or a sonar, each AUV's ``views``."""
        if self.policy is None:
            return np.zeros(states.twist.shape[:2] + (6,)), memory
        if views is None:
            wrench, memory = self.policy.act_batch(states, memory)
        else:
            wrench, memory = self.policy.act_batch(states, memory, views)
        return _clip_unit(wrench / self.scale), memory

    def gate(self, memory, obs: np.ndarray) -> np.ndarray | None:
        """``(E, N)``: 1 where the residual acts (see the module docstring), from the base's memory
        after this step's action and the observations ``obs (E, N, d)``; ``None`` without a gate (it
        acts everywhere)."""
        if self.spec.gate == "none" or self.policy is None:
            return None
        twins = (memory[0] if self.spec.base == "filtered" else memory).twin_active
        if self.spec.gate == "avoidance":
            return twins.astype(np.float64)
        sensed = unpack_observation(obs, self.layout)["obstacle_present"].any(axis=-1)
        fleet = (sensed | twins).any(axis=-1, keepdims=True)
        return np.broadcast_to(fleet, twins.shape).astype(np.float64)

    def consensus_frame(self, states, memory) -> tuple[np.ndarray, np.ndarray] | None:
        """What a ``neutral`` spec applies its residual with: the perceived attitudes ``(E, N, 3, 3)`` of
        ``states`` and the base's twins ``(E, N)`` after this step's action (``memory``); ``None``
        otherwise."""
        if not self.spec.neutral:
            return None
        twins = (memory[0] if self.spec.base == "filtered" else memory).twin_active
        return np.array(states.pose[..., :3, :3]), np.array(twins, dtype=bool)

    # ---- the model's input and output -------------------------------------------------------------
    @property
    def base_size(self) -> int:
        """Entries a frame adds to the env's observation: the base (6) and the gate (1)."""
        return 0 if self.spec.plain else 6 + (self.spec.gate != "none")

    def frames(self, obs: np.ndarray, base: np.ndarray, gate: np.ndarray | None = None) -> np.ndarray:
        """One frame per AUV from observations ``(..., N, d)``, normalised bases ``(..., N, 6)`` and,
        with a gate, the gate ``(..., N)``: float32 (the AUV axis picks each AUV's own model)."""
        if self.spec.plain:
            frame = np.asarray(obs, dtype=np.float64)
        else:
            shown = (
                base if self.spec.units == "normalised" else _per_auv(self._inertia_inv, base * self.scale)
            )
            parts = [obs, shown] if self.spec.gate == "none" else [obs, shown, np.asarray(gate)[..., None]]
            frame = np.concatenate(parts, axis=-1)
        if self.spec.obs_mean is not None:
            mean, std = np.asarray(self.spec.obs_mean), np.asarray(self.spec.obs_std)
            frame = np.clip((frame - mean) / std, -CLIP_SIGMAS, CLIP_SIGMAS)
        return frame.astype(np.float32)

    def applied(
        self, base: np.ndarray, residual: np.ndarray, gate: np.ndarray | None = None, fleet=None
    ) -> np.ndarray:
        """The normalised action the env applies for a base and the model's residual (both ``(E, N,
        6)``), the residual where ``gate (E, N)`` is 1 (everywhere without one); a ``neutral`` spec
        needs ``fleet = (rotations (E, N, 3, 3), twins (E, N))``: the AUVs' perceived attitudes (body to
        inertial) and which fly a twin (:meth:`consensus_frame`)."""
        r = _clip_unit(np.array(residual, dtype=np.float64))  # in float64, whatever the network gives
        if gate is not None and not self.spec.plain:
            r = r * np.asarray(gate)[..., None]
        if self.spec.plain:
            return r
        if self.spec.units == "normalised":
            delta = self.spec.beta * r
        else:
            delta = _per_auv(self._inertia, self.spec.beta * r) / self.scale
        if self.spec.neutral:
            if fleet is None:
                raise ValueError(
                    "a neutral residual needs the AUVs' attitudes and twins: give fleet = (rotations, twins)"
                )
            # in newtons, where a rotation means something (the normalised axes have their own limits)
            delta = consensus_neutral(delta * self.scale, *fleet) / self.scale
        return _clip_unit(base + delta)


class ResidualVecEnv(InProcessVecEnv):
    """``n_episodes * N`` AUV environments acting ``clip(base + delta(residual))``.

    Args:
        scenario, n_episodes, **kwargs: as for :class:`AUVFormationVecEnv`.
        spec: the :class:`ResidualSpec` (``beta`` and ``plain`` build one for the default spec).
        residual_weight: training only: every step also costs ``residual_weight * |r|^2 / 6`` (the
            residual's own size, on top of the env's reward), so the learner leaves the base alone
            where correcting it does not pay. 0 keeps the env's reward.
    """

    def __init__(
        self,
        scenario="random_field",
        n_episodes: int = 16,
        *,
        beta: float = 0.5,
        plain: bool = False,
        spec: ResidualSpec | None = None,
        residual_weight: float = 0.0,
        **kwargs,
    ) -> None:
        spec = ResidualSpec(beta=beta, plain=plain) if spec is None else spec
        if not (isinstance(residual_weight, (int, float)) and 0 <= residual_weight < np.inf):
            raise ValueError(f"residual_weight must be a finite number >= 0, got {residual_weight!r}")
        self.residual_weight = float(residual_weight)
        self.inner = AUVFormationVecEnv(scenario, n_episodes, **kwargs)
        fleet = self.inner.fleet
        self.adapter = ResidualAdapter(spec, fleet.scenario, fleet.action_scales, fleet.layout)
        self.render_mode = None
        frame = self.inner.observation_space.shape[0] + self.adapter.base_size
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (frame * spec.history,), np.float32)
        super().__init__(self.inner.num_envs, obs_space, self.inner.action_space)
        self._memory = self.adapter.initial_memory(fleet.n_episodes)
        self._base = np.zeros((fleet.n_episodes, fleet.n_auvs, 6))
        self._gate: np.ndarray | None = None  # (E, N) where the residual acts; None: everywhere
        self._history = History(spec.history)
        self._residual: np.ndarray | None = None
        self._consensus = None  # (attitudes, twins) for a neutral spec (ResidualAdapter.consensus_frame)

    @property
    def residual_spec(self) -> ResidualSpec:
        return self.adapter.spec

    @property
    def beta(self) -> float:
        return self.residual_spec.beta

    @property
    def plain(self) -> bool:
        return self.residual_spec.plain

    @property
    def fleet(self):
        return self.inner.fleet

    @property
    def fleet_step(self):
        """The batch's last :class:`~auv_env.env.batched.StepResult` (metrics for logging)."""
        return self.inner.last_step

    def _base_actions(self, obs: np.ndarray) -> None:
        """The base policy's normalised actions for every episode, from what each perceives: one
        batched call that advances every episode's memory; and where the residual acts. Plain RL has
        no base: its zero base stays."""
        if self.plain:
            return
        seen = self.fleet.perceived_states()
        views = self.fleet.perceived_views()
        self._base, self._memory = self.adapter.base_actions(seen, self._memory, views)
        self._consensus = self.adapter.consensus_frame(seen, self._memory)
        self._gate = self.adapter.gate(self._memory, obs.reshape(self._base.shape[:2] + (-1,)))

    def _frames(self, obs: np.ndarray) -> np.ndarray:
        frames = self.adapter.frames(obs.reshape(self._base.shape[:2] + (-1,)), self._base, self._gate)
        return frames.reshape(self.num_envs, -1)

    def reset(self):
        obs = self.inner.reset()
        self._memory = self.adapter.initial_memory(self.fleet.n_episodes)
        self._base_actions(obs)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._history.start(self._frames(obs))

    def seed(self, seed=None):
        return self.inner.seed(seed)

    def calibrate(self, steps: int) -> ResidualSpec:
        """Normalise frames by their per-entry mean and standard deviation over ``steps`` steps of the
        base policy (:meth:`base_frames`); returns the spec, which this env now uses (the next
        ``reset()`` starts training afresh)."""
        return self.normalise_with(self.base_frames(steps))

    def base_frames(self, steps: int) -> np.ndarray:
        """The raw frames ``((steps + 1) * num_envs, F)`` of ``steps`` steps of the base policy (zero
        residual) from a reset."""
        if self.residual_spec.obs_mean is not None:
            raise RuntimeError("calibration on an env that already normalises")
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"calibration steps must be an integer >= 1, got {steps!r}")
        frames = [self.reset()[:, : self._frame_size]]
        zero = np.zeros((self.num_envs, 6), dtype=np.float32)
        for _ in range(steps):
            self.step_async(zero)
            frames.append(self.step_wait()[0][:, : self._frame_size])
        return np.concatenate(frames).astype(np.float64)

    def normalise_with(self, frames: np.ndarray) -> ResidualSpec:
        """Use the normalisation of raw ``frames``: a constant entry (a flag never set) keeps scale 1."""
        std = frames.std(axis=0)
        std = np.where(std > 1e-6, std, 1.0)
        self.adapter.spec = replace(
            self.residual_spec, obs_mean=tuple(frames.mean(axis=0)), obs_std=tuple(std)
        )
        return self.residual_spec

    @property
    def _frame_size(self) -> int:
        return self.observation_space.shape[0] // self.residual_spec.history

    def step_async(self, actions) -> None:
        a = np.asarray(actions)
        expected = (self.num_envs, 6)
        if a.shape != expected:
            raise ValueError(f"residual actions must have shape {expected}, got {a.shape}")
        if a.dtype.kind != "f" or not np.isfinite(a).all():
            raise ValueError("residual actions must be finite floats")
        self._residual = a

    def step_wait(self):
        if self._residual is None:
            raise RuntimeError("step_wait() without step_async(): call step_async(actions) first")
        applied = self.adapter.applied(
            self._base, self._residual.reshape(self._base.shape), self._gate, self._consensus
        )
        cost = None
        if self.residual_weight:
            cost = self.residual_weight * (np.clip(self._residual, -1.0, 1.0) ** 2).mean(axis=1)
            if self._gate is not None:
                cost *= self._gate.reshape(-1)
        self._residual = None
        self.inner.step_async(applied.reshape(self.num_envs, 6))
        obs, rewards, dones, infos = self.inner.step_wait()
        if cost is not None:
            rewards = (rewards - cost).astype(np.float32)
        n = self.fleet.n_auvs
        final = self.inner.last_step.final_perceived
        ended = final.episodes if len(final) else np.zeros(0, dtype=np.int64)
        rows = (ended[:, None] * n + np.arange(n)).reshape(-1)
        if len(ended):
            # PPO bootstraps truncated episodes from the terminal observation: its base is the base
            # policy's action for the final state, asked without advancing its memory
            base, after = self.adapter.base_actions(
                final.batch(), self.adapter.memory_rows(self._memory, ended), self.inner.last_step.final_views
            )
            terminal = np.stack([infos[r]["terminal_observation"] for r in rows])
            gate = self.adapter.gate(after, terminal.reshape(base.shape[:2] + (-1,)))
            frames = self.adapter.frames(terminal.reshape(base.shape[:2] + (-1,)), base, gate)
            frames = frames.reshape(len(rows), -1)
            stacked = self._history.peek(rows, frames)
            for k, r in enumerate(rows):
                infos[r]["terminal_observation"] = stacked[k]
            self._memory = self.adapter.restarted(self._memory, ended)  # the episodes restarted
        self._base_actions(obs)
        frames = self._frames(obs)
        out = self._history.push(frames)
        if len(ended):
            out[rows] = self._history.restart(rows, frames[rows])
        return out, rewards, dones, infos


def consensus_neutral(wrench: np.ndarray, rotations: np.ndarray, twins: np.ndarray) -> np.ndarray:
    """Body wrenches ``(E, N, 6)`` (torque, then force) that cannot move a formation's consensus: no
    torque; the forces of AUVs flying a twin (``twins (E, N)``) as they are; the others' forces less
    their mean in the inertial frame (per episode), so that those sum to zero. ``rotations (E, N, 3,
    3)``: each AUV's attitude, body to inertial."""
    rotations = np.asarray(rotations, dtype=np.float64)
    twins = np.asarray(twins, dtype=bool)
    if rotations.shape != wrench.shape[:-1] + (3, 3) or twins.shape != wrench.shape[:-1]:
        raise ValueError(
            f"rotations and twins must have shapes {wrench.shape[:-1] + (3, 3)} and {wrench.shape[:-1]}, "
            f"got {rotations.shape} and {twins.shape}"
        )
    members = ~twins
    inertial = np.einsum("enij,enj->eni", rotations, wrench[..., 3:])
    count = members.sum(axis=1, keepdims=True)
    mean = (inertial * members[..., None]).sum(axis=1, keepdims=True) / np.maximum(count, 1)[..., None]
    inertial = np.where(members[..., None], inertial - mean, inertial)
    out = np.zeros_like(wrench)
    out[..., 3:] = np.einsum("enji,enj->eni", rotations, inertial)  # back to each body frame: R^T
    return out


def _per_auv(matrices: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """``matrices[i] @ vectors[..., i, :]``: AUV ``i``'s ``(N, 6, 6)`` matrix on its rows of ``vectors
    (..., N, 6)``."""
    return np.einsum("nij,...nj->...ni", matrices, vectors)


def _clip_unit(x: np.ndarray) -> np.ndarray:
    """``np.clip(x, -1, 1)`` in place (NaN kept), without ``np.clip``'s Python layers (on every step)."""
    np.maximum(x, -1.0, out=x)
    return np.minimum(x, 1.0, out=x)
