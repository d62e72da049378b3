"""``auv_formation_v0``: a PettingZoo ``ParallelEnv`` of AUVs flying in formation among spheres.

## Description

``N`` fully actuated AUVs (Kirchhoff dynamics with added mass and damping on SE(3), RKMK4) must hold a
formation (one desired pose per AUV relative to a formation frame) and a common velocity while not
touching spherical obstacles, some of which move. Each AUV is one agent; all agents act at once every
``control_dt`` seconds and the episode ends for all of them together.

## Action space

``Box(-1, 1, (6,), float32)`` per agent: a normalised body wrench ``(tau_1, tau_2, tau_3, u_1, u_2, u_3)``.
The applied wrench is ``clip(action, -1, 1) * scale``: out-of-range actions are clipped. ``scale`` is the
vehicle's ``(max_torque, max_force)`` if the scenario gives limits; otherwise ``action_scale`` if given,
else the default ``(2 rad/s^2 * diag J, 30 m/s^2 * diag M)`` (4-27 kN m and 163.6 kN for the paper's
vehicle): the force scale never clips the paper's controller in its scenarios, the torque scale keeps
random actions within what the integrator resolves at 0.1 s.

## Observation space

``Box(-inf, inf, (size,), float32)`` per agent; layout in :mod:`auv_env.env.observation` (own twist;
per neighbour ``X_ik``, ``e_ik`` and a flag; per nearest obstacle within ``sensing_range`` the in-plane
``d``, the in-plane relative velocity and a flag; the slot error). ``unpack_observation`` splits it.
``state()`` is the whole fleet and obstacle state (``FleetState.to_vector``, float32) for centralised
critics; ``fleet_state()`` returns it exactly (float64) for scripted policies.

## Rewards

Per agent, each term in ``info``: ``reward_formation = -formation_weight * sum_k abar_ik |X_ik|``,
``reward_velocity = -velocity_weight * sum_k abar_ik |e_ik|``, ``reward_collision = -collision_penalty``
if the agent collides (3D clearance below the safety radius, or closer than the safety radius to another
AUV), ``reward_control = -control_weight * |action|^2 / 6``. ``info`` also has the metrics of SPEC
section 10 at this step: ``formation_error``, ``formation_error_m``, ``velocity_consensus_error``,
``min_clearance`` (fleet), ``clearance`` (own), ``collision``, ``t``.

## Episode end

Terminated (all agents) when any AUV collides, the state stops being finite, or an AUV leaves the
physical envelope (faster than 20 m/s or 10 rad/s; ``info["diverged"]``); truncated at the scenario's
duration. ``agents`` is emptied at the end; ``step`` then raises until ``reset``.

## Arguments

``scenario`` (a built-in name, a TOML path, a ``Scenario``, or ``"random_field"``), ``render_mode``
(``None``, ``"rgb_array"``, ``"human"``), ``n_obstacle_observations`` (3), ``sensing_range`` (10 m),
``action_scale`` (``None``), ``formation_weight`` (1.0), ``velocity_weight`` (0.5), ``collision_penalty``
(100.0), ``control_weight`` (0.01), ``random_field`` (keyword arguments of
:func:`auv_env.world.random_field.random_field`, with ``scenario="random_field"``; a new field is drawn
from the env's generator at every reset).

## Version history

* v0: first release.
"""

from __future__ import annotations

import math
import numbers
import warnings

import gymnasium
import numpy as np
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv

from auv_env.env.core import (
    REWARD_TERMS,
    ObservationContext,
    action_scale_for,
    episode_endings,
    observe,
    reward_weights,
    rewards,
)
from auv_env.sim import advance, initial_state, perceive
from auv_env.world.random_field import random_field
from auv_env.world.scenario import Scenario, load_scenario
from auv_env.world.state import FleetState, state_size

__all__ = ["AUVFormationParallelEnv", "parallel_env"]


def _positive(name: str, value) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not (math.isfinite(value) and value >= 0)
    ):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    return float(value)


class AUVFormationParallelEnv(ParallelEnv):
    __doc__ = __doc__

    metadata = {
        "name": "auv_formation_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "multi_obstacle",
        render_mode: str | None = None,
        *,
        n_obstacle_observations: int = 3,
        sensing_range: float = 10.0,
        action_scale=None,
        formation_weight: float = 1.0,
        velocity_weight: float = 0.5,
        collision_penalty: float = 100.0,
        control_weight: float = 0.01,
        random_field: dict | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        if (
            isinstance(n_obstacle_observations, bool)
            or not isinstance(n_obstacle_observations, numbers.Integral)
            or n_obstacle_observations < 0
        ):
            raise ValueError(
                f"n_obstacle_observations must be an integer >= 0, got {n_obstacle_observations!r}"
            )
        self.render_mode = render_mode
        self._random_field = None
        if isinstance(scenario, str) and scenario == "random_field":
            self._random_field = dict(random_field or {})
            scn = self._draw_field(np.random.default_rng(0))
        else:
            if random_field is not None:
                raise ValueError("random_field=... is only used with scenario='random_field'")
            scn = load_scenario(scenario)
        self.sensing_range = _positive("sensing_range", sensing_range)
        self.weights = {
            "formation": _positive("formation_weight", formation_weight),
            "velocity": _positive("velocity_weight", velocity_weight),
            "collision": _positive("collision_penalty", collision_penalty),
            "control": _positive("control_weight", control_weight),
        }
        self._reward_weights = reward_weights(self.weights)
        self._n_obstacle_observations = int(n_obstacle_observations)
        self._set_scenario(scn)
        self._scale = action_scale_for(scn, action_scale)
        n = scn.n_auvs
        self.possible_agents = [f"auv_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self.layout = self._ctx.layout
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (self.layout.size,), np.float32)
        act_space = gymnasium.spaces.Box(-1.0, 1.0, (6,), np.float32)
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (state_size(n, len(scn.obstacles)),), np.float32
        )
        self.np_random, self._seed = seeding.np_random(None)
        self._state: FleetState | None = None
        self._steps = 0
        self._done = True
        self._figure = None
        self._perceived: FleetState | None = None

    # ---- configuration ---------------------------------------------------------------------------
    def _draw_field(self, rng) -> Scenario:
        return random_field(rng=rng, **self._random_field)

    def _set_scenario(self, scn: Scenario) -> None:
        self.scenario = scn
        self._ctx = ObservationContext.from_scenario(scn, self._n_obstacle_observations, self.sensing_range)

    @property
    def action_scale(self) -> np.ndarray:
        """Wrench (N m, N) of a unit action on each axis."""
        return self._scale.copy()

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # ---- episode -------------------------------------------------------------------------------
    def reset(self, seed=None, options=None):
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
                raise TypeError(
                    f"seed must be None or a non-negative int, got {type(seed).__name__} {seed!r}"
                )
            if seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed}")
            self.np_random, self._seed = seeding.np_random(int(seed))
        if options:
            warnings.warn(
                f"{self.metadata['name']}.reset: ignoring unknown options {sorted(options)}", stacklevel=2
            )
        if self._random_field is not None:
            self._set_scenario(self._draw_field(self.np_random))
        self._state = initial_state(self.scenario)
        self._steps = 0
        self._done = False
        self.agents = list(self.possible_agents)
        obs, info, _ = self._observe(np.zeros((self.scenario.n_auvs, 6)))
        return obs, {a: dict(info[a]) for a in self.agents}

    def _validated_actions(self, actions) -> np.ndarray:
        """``(N, 6)`` float64 actions clipped to [-1, 1], or a typed error naming what was expected."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict {{agent: array of shape (6,)}}, got {type(actions).__name__}"
            )
        if len(actions) != len(self.agents) or any(a not in actions for a in self.agents):
            unknown = [a for a in actions if a not in self.agents]
            if unknown:
                raise ValueError(f"unknown agent(s) {unknown}; the agents are {self.agents}")
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"missing action(s) for {missing}; every live agent acts every step")
        values = [np.asarray(actions[a]) for a in self.possible_agents]
        for agent, a in zip(self.possible_agents, values, strict=True):
            if a.dtype.kind != "f":
                raise TypeError(f"action of {agent} must be a float array of shape (6,), got dtype {a.dtype}")
            if a.shape != (6,):
                raise ValueError(f"action of {agent} must have shape (6,), got {a.shape}")
        out = np.array(values, dtype=np.float64)
        if not np.isfinite(out).all():
            bad = [a for a, v in zip(self.possible_agents, out, strict=True) if not np.isfinite(v).all()]
            raise ValueError(f"actions of {bad} have non-finite entries (NaN or inf)")
        return np.clip(out, -1.0, 1.0, out=out)

    def step(self, actions):
        if self._state is None:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._done:
            raise RuntimeError("the episode has ended (agents is empty): call reset() first")
        action = self._validated_actions(actions)
        state, finite = advance(
            self._state, action * self._scale, self.scenario, rng=self.np_random, report_overflow=True
        )
        if not finite.all():  # keep the last finite state, and end the episode
            state = state._replace(pose=self._state.pose, twist=self._state.twist)
        self._state = state
        self._steps += 1
        obs, info, collision = self._observe(action)
        collided, diverged = (
            bool(flag[0]) for flag in episode_endings(collision, finite[None], state.twist[None])
        )
        terminated = collided or diverged
        truncated = (not terminated) and self._steps >= self.scenario.n_steps
        rewards = {a: float(info[a]["reward"]) for a in self.possible_agents}
        for a in self.possible_agents:
            info[a]["diverged"] = diverged
        terms = {a: bool(terminated) for a in self.possible_agents}
        truncs = {a: bool(truncated) for a in self.possible_agents}
        if terminated or truncated:
            self._done = True
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terms, truncs, info

    def _observe(self, action: np.ndarray):
        st = self._state
        self._perceived = perceive(st, self.scenario, self.np_random)
        noisy = self._perceived is not st
        seen = observe(
            self._ctx,
            st.pose[None],
            st.twist[None],
            st.obstacle_center[None],
            st.obstacle_velocity[None],
            st.obstacle_radius[None],
            self._perceived.pose[None] if noisy else None,
            self._perceived.twist[None] if noisy else None,
        )
        reward, terms = rewards(seen, action[None], self._reward_weights)
        reward, terms = reward[0].tolist(), terms[0].tolist()
        errors = seen.errors[0]
        own, hit = seen.clearance[0], seen.collision[0].tolist()
        common = {
            "t": float(st.t),
            "formation_error": float(errors[0]),
            "formation_error_m": float(errors[1]),
            "velocity_consensus_error": float(errors[2]),
            "min_clearance": float(own.min()),
        }
        own = own.tolist()
        obs, info = {}, {}
        for i, agent in enumerate(self.possible_agents):
            obs[agent] = seen.obs[0, i]
            info[agent] = {
                "reward": reward[i],
                **dict(zip(REWARD_TERMS, terms[i], strict=True)),
                **common,
                "clearance": own[i],
                "collision": hit[i],
            }
        return obs, info, seen.collision

    # ---- state for centralised critics and scripted policies ----------------------------------
    def state(self) -> np.ndarray:
        if self._state is None:
            raise RuntimeError("state() before reset(): call reset() first")
        return self._state.to_vector().astype(np.float32)

    def perceived_state(self) -> FleetState:
        """The state the last observation was computed from: the true state plus the scenario's sensing
        noise (the true state when it has none). What a scripted policy should act on."""
        if self._state is None:
            raise RuntimeError("perceived_state() before reset(): call reset() first")
        return self._perceived

    def fleet_state(self) -> FleetState:
        """The exact (float64) state; copies, so the env's own state cannot be changed through it."""
        if self._state is None:
            raise RuntimeError("fleet_state() before reset(): call reset() first")
        s = self._state
        return FleetState(
            s.t,
            s.pose.copy(),
            s.twist.copy(),
            s.obstacle_center.copy(),
            s.obstacle_velocity.copy(),
            s.obstacle_radius.copy(),
            np.array(s.current, dtype=np.float64),
        )

    # ---- rendering -------------------------------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        if self._state is None:
            raise RuntimeError("render() before reset(): call reset() first")
        from auv_env.env.render import draw_frame

        if self.render_mode == "rgb_array":
            return draw_frame(self._state, self.scenario, None)
        self._figure = draw_frame(self._state, self.scenario, self._figure, human=True)
        return None

    def close(self):
        if self._figure is not None:
            from auv_env.env.render import close_figure

            close_figure(self._figure)
            self._figure = None

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_figure"] = None  # a window does not travel
        return d


def parallel_env(scenario: str | Scenario = "multi_obstacle", **kwargs) -> AUVFormationParallelEnv:
    """Make ``auv_formation_v0`` (see :class:`AUVFormationParallelEnv` for the arguments)."""
    return AUVFormationParallelEnv(scenario=scenario, **kwargs)
