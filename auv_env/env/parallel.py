"""``auv_formation_v3``: a PettingZoo ``ParallelEnv`` of AUVs flying in formation among spheres.

## Description

``N`` fully actuated AUVs (Kirchhoff dynamics with added mass and damping on SE(3), RKMK4) must hold a
formation (one desired pose per AUV relative to a formation frame) and a common velocity while not
touching spherical obstacles, some of which move. Each AUV is one agent; all agents act at once every
``control_dt`` seconds and the episode ends for all of them together.

## Action space

``Box(-1, 1, (6,), float32)`` per agent: a normalised body wrench ``(tau_1, tau_2, tau_3, u_1, u_2, u_3)``.
The applied wrench is ``clip(action, -1, 1) * scale``: out-of-range actions are clipped. ``scale`` is,
per axis, the vehicle's limit (``max_torque``, ``max_force``) where the scenario gives one; elsewhere
``action_scale`` if given, else the default ``(2 rad/s^2 * diag J, 30 m/s^2 * diag M)`` (4-27 kN m and
163.6 kN for the paper's vehicle): the force scale never clips the paper's controller in its scenarios,
the torque scale keeps random actions within what the integrator resolves at 0.1 s. An ``action_scale``
that contradicts a limit is an error naming both.

## Observation space

``Box(-inf, inf, (size,), float32)`` per agent; layout in :mod:`auv_env.env.observation` (own twist;
per neighbour ``X_ik``, ``e_ik`` and a flag; per nearest obstacle within ``sensing_range`` the in-plane
``d``, the in-plane relative velocity and a flag; the slot error). ``unpack_observation`` splits it.
``state()`` is the whole fleet and obstacle state (``FleetState.to_vector``, float32) for centralised
critics; ``fleet_state()`` returns it exactly (float64) for scripted policies.

## Rewards

Per agent, each term in ``info`` (:func:`auv_env.env.core.rewards`):

* ``reward_formation = -formation_weight * min(sum_k abar_ik |X_ik|, formation_cap)``;
* ``reward_velocity = -velocity_weight * min(sum_k abar_ik |e_ik|, velocity_cap)``;
* ``reward_collision = -collision_penalty`` if the agent collides;
* ``reward_control = -control_weight * |action|^2 / 6``;
* ``reward_progress = -progress_weight * s``, the same for every agent: ``s`` is the fleet's cruise
  error, ``|vbar - c| / |c|`` capped at 2 (``vbar`` the AUVs' mean inertial velocity now, ``c`` its
  value at reset: 0 cruising on, 1 standing still, turned 60 degrees or diving at cruise speed, 2
  backing away; 0 for a fleet that started at rest). Without it the cheapest formation is one that
  never reaches the obstacles, or that leaves their plane;
* ``reward_termination``: on the step the episode terminates (collision, divergence, leaving the
  envelope), ``-(formation_weight * formation_cap + velocity_weight * velocity_cap + control_weight +
  2 progress_weight)`` for each step left to the time limit, for every agent.

Every surviving step costs at most ``formation_weight * formation_cap + velocity_weight * velocity_cap +
control_weight + 2 progress_weight``, so an episode that terminates early is charged at least what its
remaining steps could have cost: no policy scores better by ending the episode (the caps, 50 and 20 by
default, are 3x and 2x above what the paper's controller ever reaches).

``info`` also has the metrics at this step: ``formation_error``, ``formation_error_m``,
``velocity_consensus_error``, ``min_clearance`` (fleet), ``clearance`` (own), ``collision``,
``diverged``, ``TimeLimit.truncated``, ``t``. Reset infos carry the same keys.

## Safety

Every AUV carries a safety sphere of radius ``controller.safety_radius`` (``r_s``): an agent collides
when its 3D clearance to an obstacle's surface is below ``r_s`` or its centre is closer than ``2 r_s``
to another AUV's (the two spheres touch). The controller's inter-agent avoidance and ``metrics.json``
use the same definition (:mod:`auv_env.world.obstacles`).

## Episode end

Terminated (all agents) when any AUV collides, the state stops being finite, or an AUV leaves the
physical envelope (faster than 20 m/s or 10 rad/s; ``info["diverged"]``); truncated after
``max_cycles`` steps (the scenario's duration by default), with ``info["TimeLimit.truncated"]`` set.
``agents`` is emptied at the end; ``step`` then raises until ``reset``.

## One step

The env is a view of :attr:`batch`, a :class:`~auv_env.env.batched.BatchedFleet` of one episode
without auto-reset: its step is the batch's compiled step, the same code that steps 4,096 episodes, so
the env and the batch give the same episodes by construction. ``env.np_random`` is the batch's
episode generator.

## Threads

Beside torch (a client's training loop), making or resetting the env sets torch's and numba's thread
counts to one once, unless a count was chosen (``AUV_ENV_THREADS``, ``OMP_NUM_THREADS``, or a
``torch.set_num_threads`` to other than the default): :func:`auv_env.threads.share_with_torch`.

## Arguments

``scenario`` (a built-in or generated scenario name, a TOML path, or a ``Scenario``), ``render_mode``
(``None``, ``"rgb_array"``, ``"human"``), then the settings every env takes
(:class:`~auv_env.env.settings.EnvSettings`): ``max_cycles`` (steps per episode; overrides the scenario's
duration), ``duration`` (seconds, the same in time; both together must agree),
``n_obstacle_observations`` (3), ``sensing_range`` (10 m), ``action_scale`` (``None``),
``formation_weight`` (1.0), ``velocity_weight`` (0.5), ``collision_penalty`` (100.0),
``control_weight`` (0.01), ``formation_cap`` (50), ``velocity_cap`` (20), ``progress_weight``
(:data:`~auv_env.env.core.PROGRESS_WEIGHT`), ``random_field`` (keyword
arguments of the generator of a generated scenario such as ``"random_field"``; a new scenario is drawn
from the env's generator at every reset; ``{"n_auvs": [lo, hi]}`` draws the fleet's size too:
``possible_agents`` is the largest fleet, ``agents`` the drawn one), ``max_neighbours`` (``None``: a
slot per topology neighbour in index order; an integer ``D``: the ``D`` nearest, nearest first, one
observation size for every fleet), ``terminate`` (``"fleet"`` or ``"agent"``), ``shield``,
``neighbour_ages``. ``state()`` ends with the ``N`` presence flags. ``reset`` takes no options: any
given are ignored.

## Version history

* v3: the progress term charges the fleet's whole velocity error from its cruise, ``|vbar - c| / |c|``
  in ``[0, 2]``, not only its shortfall along ``c``: under v2 a fleet that sped up could turn or dive
  for free, and a residual trained on it took its fleet under the spheres, 12-35 m below the plane of
  ``multi_obstacle`` and up to 99 degrees off course (``python -m benchmarks.heading``).
* v2 (removed; making it raises an error that names v3): the progress term ``reward_progress =
  -progress_weight * s``, the fleet's cruise shortfall ``s`` (``1 - vbar . c / |c|^2`` in ``[0, 2]``:
  ``vbar`` the AUVs' mean inertial velocity, ``c`` their mean at reset), the same for every agent; the
  termination charge includes its bound. v1 paid a fleet for
  braking to a stop before the obstacles: the paper's controller plus a gentle brake doubled its
  return on ``multi_obstacle``, and a residual trained on v1 learned exactly that.
* v1 (removed; making it raises an error that names v3): termination is charged for the steps it
  skips and the per-step terms are capped (v0 paid for
  ending episodes: full thrust out of the envelope scored better than the paper's controller); one
  safety definition (two AUVs collide within ``2 r_s``, not ``r_s``); the action scale per axis with
  partial limits; reset infos with every step key; ``max_cycles``; ``TimeLimit.truncated``.
* v0: first release (removed; making it raises an error that names v3).
"""

from __future__ import annotations

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from auv_env.checks import is_integer
from auv_env.env.batched import BatchedFleet
from auv_env.env.core import REWARD_TERMS, rewards
from auv_env.env.settings import EnvSettings
from auv_env.world.knowledge import FleetViews
from auv_env.world.state import FleetState, state_size

__all__ = ["INFO_KEYS", "AUVFormationParallelEnv", "parallel_env"]

#: Every info dict (reset and step) has exactly these keys, so clients that build their specs from the
#: reset infos (TorchRL, BenchMARL) see what every step returns.
INFO_KEYS = (
    "reward",
    *REWARD_TERMS,
    "t",
    "formation_error",
    "formation_error_m",
    "velocity_consensus_error",
    "min_clearance",
    "clearance",
    "collision",
    "diverged",
    "TimeLimit.truncated",
)


class AUVFormationParallelEnv(ParallelEnv):
    __doc__ = __doc__

    metadata = {
        "name": "auv_formation_v3",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, scenario="multi_obstacle", render_mode: str | None = None, **settings) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}"
            )
        self.render_mode = render_mode
        #: The one-episode :class:`~auv_env.env.batched.BatchedFleet` this env is a view of.
        self.batch = BatchedFleet(EnvSettings.of(scenario, settings, "auv_formation_v3"), 1, autoreset=False)
        self.settings = self.batch.settings
        self.max_cycles = self.settings.max_cycles
        self.sensing_range = self.settings.sensing_range
        self.weights = self.settings.weights
        #: The scenario of the current episode (for a generated family, the one drawn at the last reset).
        self.scenario = self.batch.scenario
        self.layout = self.batch.layout
        n = self.scenario.n_auvs
        self.possible_agents = [f"auv_{i}" for i in range(n)]
        self.agents: list[str] = []
        obs_space, act_space = self.batch.observation_space, self.batch.action_space
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        #: :meth:`state`'s space: the fleet's state vector, then each AUV's presence flag
        self.state_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (state_size(n, len(self.scenario.obstacles)) + n,), np.float32
        )
        self._started = False
        self._done = True
        self._figure = None
        self._view = None
        self._no_display = False

    # ---- configuration ---------------------------------------------------------------------------
    @property
    def np_random(self) -> np.random.Generator:
        """The episode's generator (the batch's): random fields, the current and the sensing noise."""
        return self.batch.generator(0)

    @np_random.setter
    def np_random(self, rng: np.random.Generator) -> None:
        self.batch.set_generator(0, rng)

    @property
    def action_scale(self) -> np.ndarray:
        """Wrench (N m, N) of a unit action on each axis, of the fleet's vehicle (a fleet that mixes
        vehicles raises :class:`~auv_env.world.scenario.MixedFleetError`: see :attr:`action_scales`)."""
        return self.batch.action_scale

    @property
    def action_scales(self) -> np.ndarray:
        """``(N, 6)``: each AUV's wrench (N m, N) of a unit action, its vehicle's, in agent order."""
        return self.batch.action_scales

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # ---- episode -------------------------------------------------------------------------------
    def reset(self, seed=None, options=None):
        if seed is not None:
            if not is_integer(seed):
                raise TypeError(
                    f"seed must be None or a non-negative int, got {type(seed).__name__} {seed!r}"
                )
            if seed < 0:
                raise ValueError(f"seed must be a non-negative int, got {seed}")
        # no reset options are defined: any given are ignored, as Gymnasium's own envs do, so that the
        # ecosystems' checkers (PettingZoo's api_test passes one) run without noise
        obs = self.batch.reset(seeds=None if seed is None else [int(seed)])
        self.scenario = self.batch.episode_scenario(0)
        self._started = True
        self._done = False
        if self._view is not None:
            self._view.reset()  # a new episode: no trails from the last one
        here = self.batch.present[0]
        self.agents = [a for a, p in zip(self.possible_agents, here.tolist(), strict=True) if p]
        # reset infos carry every step key: the terms of the initial state, without an action
        seen = self.batch.last_reset
        no = np.zeros(1, dtype=np.bool_)
        still = np.zeros((1, self.scenario.n_auvs, 6))
        batch = self.batch
        reward, terms = rewards(
            seen, still, self.settings.reward_weights, no, np.array([float(self.max_cycles)]), batch.pose,
            batch.twist, batch.cruise, batch.present,
        )  # fmt: skip
        obs, _, info = self._outputs(
            obs[0], reward, terms, seen.errors, seen.clearance, seen.collision, no, no, no, self.agents
        )
        return obs, info

    def _validated_actions(self, actions) -> np.ndarray:
        """``(1, N, 6)`` float actions, or a typed error naming what was expected (non-finite entries:
        the batch refuses them, and :meth:`step` names the agents). An action for an agent that has left
        (``terminate="agent"``) is ignored, as wrappers that mask the done agents send them."""
        if not isinstance(actions, dict):
            raise TypeError(
                f"actions must be a dict {{agent: array of shape (6,)}}, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self.possible_agents]
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown}; the agents are {self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"missing action(s) for {missing}; every live agent acts every step")
        gone = np.zeros(6)  # an agent that has left: no action (the step gives it no thrust)
        live = set(self.agents)
        values = [np.asarray(actions[a]) if a in live else gone for a in self.possible_agents]
        for agent, a in zip(self.possible_agents, values, strict=True):
            if a.dtype.kind != "f":
                raise TypeError(f"action of {agent} must be a float array of shape (6,), got dtype {a.dtype}")
            if a.shape != (6,):
                raise ValueError(f"action of {agent} must have shape (6,), got {a.shape}")
        return np.array(values, dtype=np.float64)[None]

    def step(self, actions):
        if not self._started:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._done:
            raise RuntimeError("the episode has ended (agents is empty): call reset() first")
        action = self._validated_actions(actions)
        try:
            r = self.batch.step(action)
        except ValueError:
            bad = [
                a for a, v in zip(self.possible_agents, action[0], strict=True) if not np.isfinite(v).all()
            ]
            if not bad:
                raise
            raise ValueError(f"actions of {bad} have non-finite entries (NaN or inf)") from None
        live = self.agents  # the agents that acted: each gets its step, its last if it leaves
        out = self._outputs(
            r.obs[0], r.reward, r.terms, r.errors, r.clearance, r.collision, r.terminated, r.truncated,
            r.diverged, live,
        )  # fmt: skip
        ended = bool(r.terminated[0] or r.truncated[0])
        leaving = dict(zip(self.possible_agents, r.leaving[0].tolist(), strict=True))
        truncated = bool(r.truncated[0])
        # an agent that leaves before the time limit terminates (a failure, a loss: design section 20)
        terms = {a: leaving[a] and not truncated for a in live}
        truncs = {a: truncated for a in live}
        self.agents = [a for a in live if not leaving[a]]
        if ended:
            self._done = True
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return out[0], out[1], terms, truncs, out[2]

    def _outputs(
        self, obs, reward, terms, errors, clearance, collision, terminated, truncated, diverged, live=None
    ):  # fmt: skip
        """Per-agent observations, rewards and infos (the keys of :data:`INFO_KEYS`) from the batch's
        arrays of one step (leading axis: the one episode), for the agents ``live`` (all by default)."""
        obs = obs.copy()  # the batch's is read-only; a caller may edit its own in place
        reward, terms, own, hit = reward[0].tolist(), terms[0].tolist(), clearance[0], collision[0].tolist()
        formation, formation_m, velocity = errors[0].tolist()
        fleet = (float(self.batch.t[0]), formation, formation_m, velocity, float(own.min()))
        ends = (bool(diverged[0]), bool(truncated[0]))
        own = own.tolist()
        agents = self.possible_agents
        keep = set(agents if live is None else live)
        info = {
            agent: dict(zip(INFO_KEYS, (reward[i], *terms[i], *fleet, own[i], hit[i], *ends), strict=True))
            for i, agent in enumerate(agents)
            if agent in keep
        }
        return (
            {a: o for a, o in zip(agents, obs, strict=True) if a in keep},
            {a: r for a, r in zip(agents, reward, strict=True) if a in keep},
            info,
        )

    # ---- state for centralised critics and scripted policies ----------------------------------
    def _check_started(self, name: str) -> None:
        if not self._started:
            raise RuntimeError(f"{name}() before reset(): call reset() first")

    def state(self) -> np.ndarray:
        """The global state for a centralised critic, ``float32``: :meth:`FleetState.to_vector
        <auv_env.world.state.FleetState.to_vector>` of the exact state with the pose and twist of every
        AUV not in the fleet zeroed (one that has left, or is beyond a drawn fleet size), then the ``N``
        presence flags (1 present, 0 not)."""
        self._check_started("state")
        st = self.batch.state(0)
        here = st.present
        st = st._replace(pose=st.pose * here[:, None, None], twist=st.twist * here[:, None])
        return np.concatenate([st.to_vector(), here]).astype(np.float32)

    def perceived_state(self) -> FleetState:
        """The state the last observation was computed from: the true state plus the scenario's sensing
        noise (the true state when it has none). What a scripted policy should act on. Copies, so a
        policy that edits them cannot move the fleet. Under a ``[communication]`` channel or a
        ``[sonar]``, each AUV knows only its own row of it: what it knows of the others and of the
        obstacles is :meth:`perceived_views`."""
        self._check_started("perceived_state")
        return self.batch.perceived_state(0)

    def perceived_views(self) -> FleetViews | None:
        """Under a channel or a sonar, each AUV's own view (design section 18): per AUV, the newest
        packet it holds from every other AUV and its stamp, and the obstacles its sonar sees, as a
        :class:`~auv_env.world.knowledge.FleetViews` of one episode (leading axis 1, as policies'
        ``act_batch`` take it); ``None`` without them. Copies."""
        self._check_started("perceived_views")
        return self.batch.perceived_views()

    def fleet_state(self) -> FleetState:
        """The exact (float64) state; copies, so the env's own state cannot be changed through it."""
        self._check_started("fleet_state")
        return self.batch.state(0)

    # ---- rendering -------------------------------------------------------------------------------
    def render(self, mode: str | None = None):
        """Render in the env's ``render_mode``. ``mode`` is accepted for callers of the old API (RLlib's
        ``ParallelPettingZooEnv`` passes one); a mode other than the env's is ignored with a warning."""
        if mode is not None and mode != self.render_mode:
            gymnasium.logger.warn(
                f"render({mode!r}): this env renders in its render_mode {self.render_mode!r}, fixed at "
                "construction; the argument is ignored"
            )
        if self.render_mode is None:
            gymnasium.logger.warn(
                "render() called without a render_mode; pass render_mode='rgb_array' or 'human'"
            )
            return None
        self._check_started("render")
        from auv_env.env.render import FleetView, human_figure

        if self.render_mode == "human" and self._no_display:
            return None
        if self._view is None or self._view.scenario is not self.scenario:  # a new draw: a new view
            if self.render_mode == "human":
                self.close()  # this env's previous window, if any
                self._figure = human_figure()
                if self._figure is None:  # no display: warned once, nothing to draw
                    self._no_display = True
                    return None
            self._view = FleetView(self.scenario, figure=self._figure)
        self._view.frame(self.batch.state(0))
        if self.render_mode == "rgb_array":
            return self._view.image()
        self._view.show()
        return None

    def close(self):
        if self._figure is not None:
            from auv_env.env.render import close_figure

            close_figure(self._figure)
            self._figure = None
        self._view = None
        self._no_display = False

    def __getstate__(self):
        d = self.__dict__.copy()
        d["_figure"] = d["_view"] = None  # a window does not travel
        return d


def parallel_env(scenario="multi_obstacle", **kwargs) -> AUVFormationParallelEnv:
    """Make ``auv_formation_v3`` (see :class:`AUVFormationParallelEnv` for the arguments)."""
    return AUVFormationParallelEnv(scenario=scenario, **kwargs)
