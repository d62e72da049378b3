"""The contenders: every policy an evaluation, the study or a sweep runs, built from its spec string
(:mod:`training.contender`) and driven through one interface, ``act(seen, memory) -> (action,
memory)`` over a batch of episodes.

* :class:`ScriptedContender`: ``reference``, ``filtered``, ``zero`` and ``apf``; a body wrench (N m, N) from
  the perceived state.
* :class:`LearnedContender`: ``residual:PATH`` and ``ppo:PATH``; the env's normalised action from the
  observation (and, for a residual, the base policy's action on the perceived state), through the
  model's :class:`~training.residual.ResidualAdapter`, the same one that trained it.

:func:`load_contender` reads a spec (and its model, once); the :class:`ContenderFactory` it returns
builds the contender for a scenario or an env. :func:`make_contender` does both.

Imports torch and stable-baselines3 (as :mod:`training.residual` does): the command line and the
simulator reach this module only for a contender, through :mod:`training.contender`'s specs.
"""

from __future__ import annotations

import json
import re
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from auv_env.env.core import fleet_action_scale
from baselines import ConsensusGyroPolicy, ControllerMemory
from baselines.consensus_gyro import predictor_policy
from baselines.potential_field import APF_GAINS, PotentialFieldGains, PotentialFieldPolicy
from baselines.shield import Shield, ShieldSettings
from baselines.state_filter import (
    ACCELERATION_NOISE,
    ANGULAR_ACCELERATION_NOISE,
    FilteredPolicy,
    FilterMemory,
    KalmanStateFilter,
)
from training.contender import SHIELDED, Contender, ContenderSpec, Seen, SpecError, parse_spec
from training.model_file import METADATA, ModelFileError, check_model_file, load_model
from training.residual import History, ResidualAdapter, ResidualSpec

__all__ = [
    "ContenderFactory",
    "IncompleteModelWarning",
    "LearnedContender",
    "ScriptedContender",
    "ShieldedContender",
    "deterministic_actor",
    "load_contender",
    "make_contender",
]

#: The Kalman filter's process noise (m^2/s^3, rad^2/s^3) of the ``filtered`` contender: the validated
#: defaults of :mod:`baselines.state_filter` (``auv-env study select-filter``).
FILTER_NOISE = (ACCELERATION_NOISE, ANGULAR_ACCELERATION_NOISE)


class _Bound(NamedTuple):
    """What a contender is built for: the scenario, the env's action scales (``(N, 6)``, each AUV's)
    and observation layout."""

    scenario: Any
    action_scale: np.ndarray
    layout: Any


def _bound(target) -> _Bound:
    """An env (anything with ``scenario``, ``action_scales`` and ``layout``, as ``auv_env.parallel_env``)
    or a :class:`~auv_env.world.scenario.Scenario` (the env's default action scale, no layout: enough
    for the scripted contenders and for learned ones without an observation gate)."""
    if hasattr(target, "scenario") and hasattr(target, "action_scales"):
        return _Bound(target.scenario, np.asarray(target.action_scales), getattr(target, "layout", None))
    if hasattr(target, "vehicles") and hasattr(target, "n_auvs"):
        return _Bound(target, fleet_action_scale(target), None)
    raise TypeError(f"a contender is built for a Scenario or an env, got {type(target).__name__}")


class ScriptedContender:
    """A scripted policy as a contender: ``reference``, ``predictor`` (the reference on neighbour states
    propagated from their packets, under a channel), ``filtered`` (``filter_noise``: the Kalman
    filter's process noise), ``zero`` or ``apf`` (``apf_gains``: its
    :class:`~baselines.potential_field.PotentialFieldGains`). Acts in ``"wrench"`` units on
    ``seen.state``."""

    units = "wrench"

    def __init__(
        self,
        kind: str,
        scenario,
        *,
        filter_noise: tuple = FILTER_NOISE,
        apf_gains: PotentialFieldGains = APF_GAINS,
        name: str | None = None,
    ):
        self.kind, self.name = kind, name or kind
        self.n = scenario.n_auvs
        if kind == "zero":
            self.policy = None
        elif kind == "reference":
            self.policy = ConsensusGyroPolicy(scenario)
        elif kind == "predictor":
            self.policy = predictor_policy(scenario)
        elif kind == "filtered":
            q, q_w = filter_noise
            noise = {"acceleration_noise": q, "angular_acceleration_noise": q_w}
            state_filter = KalmanStateFilter.for_scenario(scenario, **noise)
            self.policy = FilteredPolicy(ConsensusGyroPolicy(scenario), state_filter)
        elif kind == "apf":
            self.policy = PotentialFieldPolicy(scenario, apf_gains)
        else:
            raise SpecError(
                f"{kind!r} is no scripted contender; expected reference, predictor, filtered, zero or apf"
            )

    def initial_memory(self, episodes: int):
        if self.kind == "zero":
            return None
        if self.kind == "apf":
            return self.policy.initial_memory(episodes)
        controller = ControllerMemory.initial(self.n, episodes)
        if self.kind == "filtered":
            return controller, FilterMemory.initial((episodes, self.n))
        return controller

    def act(self, seen: Seen, memory):
        if self.policy is None:
            return np.zeros(seen.state.twist.shape[:2] + (6,)), memory
        if self.kind == "apf" and seen.views is not None:
            raise ValueError(
                "apf acts on the shared state: it cannot fly a scenario with a channel or a sonar"
            )
        if seen.views is None:
            return self.policy.act_batch(seen.state, memory)
        return self.policy.act_batch(seen.state, memory, seen.views)


class LearnedMemory(NamedTuple):
    """A learned contender's memory: its base policy's, and the frames its model saw last
    (``(E * N, history, F)``, newest first; ``None`` before the first step)."""

    base: Any
    frames: np.ndarray | None


class LearnedContender:
    """A trained model as a contender (``residual:PATH`` or ``ppo:PATH``): each step, the base
    policy's action on ``seen.state`` (none for plain PPO), the gate, the model's frame stack of
    ``seen.observation`` and the base, the model's deterministic residual, and the applied
    ``clip(base + delta(residual))``: ``"normalised"`` units, as the env takes them."""

    units = "normalised"

    def __init__(self, name: str, model, spec: ResidualSpec, bound: _Bound) -> None:
        self.name, self.model, self.spec = name, model, spec
        self.adapter = ResidualAdapter(spec, bound.scenario, bound.action_scale, bound.layout)
        self.actor = deterministic_actor(model)

    def check_observation(self, size: int, where: str) -> None:
        """Refuse an env whose observations (``size`` entries per AUV) the model was not trained on."""
        want = (size + self.adapter.base_size) * self.spec.history
        have = self.model.observation_space.shape
        if have != (want,):
            raise ValueError(
                f"{self.name} takes observations of {have[0]} entries, but {where} gives {want}: it was "
                "trained on another fleet or obstacle count"
            )

    def initial_memory(self, episodes: int) -> LearnedMemory:
        return LearnedMemory(self.adapter.initial_memory(episodes), None)

    def act(self, seen: Seen, memory: LearnedMemory):
        if seen.observation is None:
            raise ValueError(f"{self.name} reads the env's observation: give Seen(state, observation)")
        obs = np.asarray(seen.observation)
        base, base_memory = self.adapter.base_actions(seen.state, memory.base, seen.views)
        gate = self.adapter.gate(base_memory, obs)
        rows = obs.shape[0] * obs.shape[1]
        frames = self.adapter.frames(obs, base, gate).reshape(rows, -1)
        history = History(self.spec.history)
        if memory.frames is None:
            x = history.start(frames)
        else:
            history.frames = memory.frames
            x = history.push(frames)
        residual = self.actor(x).reshape(base.shape)
        consensus = self.adapter.consensus_frame(seen.state, base_memory)
        applied = self.adapter.applied(base, residual, gate, consensus)
        return applied, LearnedMemory(base_memory, history.frames)


class ShieldedContender:
    """Any contender with the safety shield (:class:`baselines.shield.Shield`) on its action: the inner
    contender's action as a wrench (a normalised one times the env's action scale, clipped as the env
    clips it), then the closest wrench that keeps every safety sphere clear, within the env's action
    scale (the limits the env applies). Acts in ``"wrench"`` units on ``seen.state``; its memory is the
    inner contender's. :attr:`last_status` holds the shield's status per AUV of the last call."""

    units = "wrench"

    def __init__(self, inner, bound: _Bound, settings: ShieldSettings | None = None) -> None:
        self.inner, self.name = inner, f"shielded:{inner.name}"
        self.scale = np.asarray(bound.action_scale, dtype=np.float64)
        self.shield = Shield(bound.scenario, settings, limit=self.scale)
        self.last_status = None

    def initial_memory(self, episodes: int):
        return self.inner.initial_memory(episodes)

    def act(self, seen: Seen, memory):
        if seen.views is not None:
            raise ValueError(
                f"{self.name}: the shield acts on every AUV's state and every obstacle, which a scenario "
                "with a channel or a sonar does not give its AUVs"
            )
        action, memory = self.inner.act(seen, memory)
        if self.inner.units == "normalised":
            wrench = np.clip(action, -1.0, 1.0) * self.scale
        else:
            wrench = np.clip(action, -self.scale, self.scale)
        s = seen.state
        wrench, self.last_status = self.shield(
            s.pose, s.twist, wrench, s.obstacle_center, s.obstacle_velocity, s.obstacle_radius
        )
        return wrench, memory


def deterministic_actor(model):
    """``x (rows, F) -> actions (rows, 6)``: ``model.predict(x, deterministic=True)`` without its
    per-call overhead (mode switches, checks): the same operations, so the same numbers
    (``tests/test_protocol.py``), in a third of the time."""
    policy = model.policy
    policy.set_training_mode(False)
    low, high = model.action_space.low, model.action_space.high

    def act(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            obs = torch.as_tensor(np.asarray(x, dtype=np.float32))
            features = policy.extract_features(obs, policy.pi_features_extractor)
            mean = policy.action_net(policy.mlp_extractor.forward_actor(features))
        return np.clip(mean.numpy(), low, high)

    return act


@dataclass
class ContenderFactory:
    """A spec read once (its model loaded): ``factory(env_or_scenario)`` builds the contender.

    ``kind`` in reference / filtered / zero / apf / residual / ppo; ``model`` the SB3 model of a learned one
    and ``spec`` the :class:`ResidualSpec` its input and output follow; ``filter_noise`` the process
    noise of ``filtered``, ``apf_gains`` the repulsion's gains of ``apf``."""

    name: str
    kind: str
    model: object = None
    spec: ResidualSpec = field(default_factory=ResidualSpec)
    filter_noise: tuple = FILTER_NOISE
    apf_gains: PotentialFieldGains = APF_GAINS
    shielded: bool = False
    shield_settings: ShieldSettings | None = None
    #: the env settings the contender must fly with (a model trained with ``neighbour_ages``)
    env_settings: dict = field(default_factory=dict)

    @property
    def beta(self) -> float:
        return self.spec.beta

    def __call__(self, target) -> Contender:
        bound = _bound(target)
        contender = self._bare(bound)
        return ShieldedContender(contender, bound, self.shield_settings) if self.shielded else contender

    def _bare(self, bound: _Bound) -> Contender:
        if self.model is None:
            return ScriptedContender(
                self.kind, bound.scenario, filter_noise=self.filter_noise, apf_gains=self.apf_gains,
                name=self.name,
            )  # fmt: skip
        return LearnedContender(self.name, self.model, self.spec, bound)


def load_contender(spec: str) -> ContenderFactory:
    """The factory of a spec (:func:`training.contender.parse_spec`): ``reference``, ``filtered``,
    ``zero``, ``apf``, ``residual:PATH[.zip]`` or ``ppo:PATH[.zip]``; a learned one's model is loaded
    here, and refused if it carries no training metadata or was trained as the other kind."""
    parsed = parse_spec(spec)
    if parsed.shielded:
        bare = load_contender(str(ContenderSpec(parsed.kind, parsed.path)))
        return replace(bare, name=SHIELDED + bare.name, shielded=True)
    if parsed.path is None:
        return ContenderFactory(parsed.kind, parsed.kind)
    return _load_model(parsed)


def _load_model(parsed: ContenderSpec) -> ContenderFactory:
    kind, path = parsed.kind, parsed.path
    with_zip = path.parent / f"{path.name}.zip"  # not with_suffix: run names may hold dots
    if not path.exists() and with_zip.exists():
        path = with_zip
    if not path.exists():
        raise ValueError(f"no model at {str(path)!r}")
    meta = check_model_file(path)
    if meta is None:
        raise ModelFileError(
            path,
            f"carries no training metadata ({METADATA}: mode, beta, the residual spec) and has no "
            f"{path.name.removesuffix('.zip')}.toml beside it; models written by auv-env train carry both",
        )
    mode = meta.get("mode", "residual")
    if (kind == "residual") != (mode == "residual"):
        want = "residual" if mode == "residual" else "ppo"
        raise ValueError(f"{path} was trained with mode = {mode!r}: evaluate it as {want}:{path}")
    if kind == "residual" and "beta" not in meta:
        raise ModelFileError(path, "its metadata gives no beta (the residual's scale)", METADATA)
    try:
        spec = ResidualSpec.from_metadata(meta)
    except (TypeError, ValueError) as err:
        raise ModelFileError(path, f"its residual spec cannot be read: {err}", METADATA) from None
    name = f"{kind}:{path.name.removesuffix('.zip')}"
    if meta.get("complete") is False and not _partial_on_purpose(path):  # an interrupted run's model
        name += f" (incomplete: {_timesteps(meta)})"
        warnings.warn(
            f"{path} is from a run that did not finish ({_timesteps(meta)}); its rows say incomplete",
            IncompleteModelWarning,
            stacklevel=2,
        )
    config = meta.get("config") or {}
    settings = {"neighbour_ages": True} if config.get("neighbour_ages") else {}
    if config.get("max_neighbours"):  # its observation's layout, whatever the fleet's size
        settings["max_neighbours"] = int(config["max_neighbours"])
    return ContenderFactory(name, kind, load_model(path, device="cpu"), spec, env_settings=settings)


def _partial_on_purpose(path: Path) -> bool:
    """A checkpoint (``NAME_STEPS_steps.zip``) or a shipped selection (listed by ``selection.json``
    beside it) is partial by choice; another model whose run did not complete was interrupted."""
    if re.search(r"_\d+_steps\.zip$", path.name) is not None:
        return True
    selection = path.parent / "selection.json"
    try:
        listed = json.loads(selection.read_text()).get("seeds", []) if selection.is_file() else []
        return any(isinstance(s, dict) and s.get("model") == path.name for s in listed)
    except (OSError, ValueError, AttributeError):  # an unreadable selection lists nothing
        return False


class IncompleteModelWarning(UserWarning):
    """A model whose metadata says its run did not complete (``complete = false``)."""


def _timesteps(meta: dict) -> str:
    done, total = meta.get("timesteps"), meta.get("total_timesteps")
    if isinstance(done, int) and isinstance(total, int):
        return f"{done:,} of {total:,} timesteps"
    return "timesteps unknown"


def make_contender(spec: str, target) -> Contender:
    """The contender of ``spec`` (see :mod:`training.contender`) for ``target``: an env (its scenario,
    ``action_scale`` and observation ``layout``) or a :class:`~auv_env.world.scenario.Scenario`.
    A bad spec is a :class:`~training.contender.SpecError` naming the valid forms."""
    return load_contender(spec)(target)


def model_path(spec: str) -> Path | None:
    """The model file a spec names (``None`` for a scripted one)."""
    return parse_spec(spec).path
