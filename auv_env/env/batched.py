"""``E`` episodes of ``N`` AUVs stepped together: the one place a step of the environment is computed.

A step is one compiled call (:mod:`auv_env.env.step`): actions to wrenches, RKMK4, obstacles and clock,
perception, observation, episode ends and rewards. The ParallelEnv (and through it the AEC and the
Gymnasium envs) is a view of a batch of one episode without auto-reset, and ``simulate`` closes its
loop on one too, so every env and the simulator share this step by construction. Episode ``e`` seeded
with ``s`` is the ParallelEnv's episode after ``reset(seed=s)``, including the random fields it draws;
with auto-reset the resets after it ends continue its own generator.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cached_property

import numba
import numpy as np
from gymnasium.utils import seeding

from auv_env.checks import is_integer
from auv_env.dynamics.rigid_body import STATUS_BAD_INPUT, STATUS_OVERFLOW
from auv_env.env.core import (
    MAX_ANGULAR_RATE,
    MAX_SPEED,
    PARALLEL_EPISODES,
    ObservationBuffers,
    fleet_cruise,
    observe,
)
from auv_env.env.settings import EnvSettings
from auv_env.env.step import (
    STATUS_BAD_ACTIONS,
    StepInputs,
    StepOutputs,
    StepSettings,
    draw_normals,
    restart_episodes,
    step_batch,
)
from auv_env.threads import Governor, share_with_torch
from auv_env.world.events import EVENT_SLACK, EventArrays
from auv_env.world.knowledge import FleetViews, InformSettings, Knowledge, inform_reset
from auv_env.world.random_field import SCENARIO_ARGUMENTS, FieldDraw, FieldSampler, initial_state_of
from auv_env.world.scenario import Scenario, ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState, initial_state

__all__ = ["BatchedFleet", "FinalObservations", "FinalStates", "StepResult"]


class _EndedEpisodes(Mapping):
    """A mapping keyed by the episodes that ended at a step, row ``j`` of its arrays for
    ``episodes[j]``; the lookup table is built on first access (most steps' consumers never look)."""

    episodes: np.ndarray

    @cached_property
    def _row(self) -> dict[int, int]:
        return {int(e): j for j, e in enumerate(self.episodes)}

    def __iter__(self):
        return iter(self._row)

    def __len__(self) -> int:
        return len(self.episodes)


class FinalStates(_EndedEpisodes):
    """``{episode: FleetState}`` of the episodes that ended at a step, as they perceived their final
    state: rows ``(D, ...)`` copied by the step before the episodes restarted, row ``j`` for
    ``episodes[j]``. A ``FleetState`` is built only when asked for, so a step pays nothing for consumers
    that never look."""

    def __init__(self, episodes: np.ndarray, t, pose, twist, center, velocity, radius, current) -> None:
        self.episodes = np.asarray(episodes)
        self._t = t
        self._arrays = (pose, twist, center, velocity, radius, current)

    def __getitem__(self, e: int) -> FleetState:
        j = self._row[e]
        return FleetState(float(self._t[j]), *(a[j] for a in self._arrays))

    def batch(self) -> FleetState:
        """All of them as one ``FleetState`` of ``(D, ...)`` arrays, in the order of :attr:`episodes`."""
        return FleetState(self._t, *self._arrays)


class FinalObservations(_EndedEpisodes):
    """``{episode: (N, size) observation}`` of the episodes that ended at a step: rows ``(D, N, size)``
    copied by the step before they restarted, row ``j`` for ``episodes[j]``."""

    def __init__(self, episodes: np.ndarray, obs: np.ndarray) -> None:
        self.episodes = np.asarray(episodes)
        self._obs = obs

    def __getitem__(self, e: int) -> np.ndarray:
        return self._obs[self._row[e]]


class StepResult:
    """One batched step: arrays with leading axes ``(E, N)`` (``(E,)`` for episode flags)."""

    __slots__ = (
        "obs",
        "reward",
        "terms",
        "terminated",
        "truncated",
        "diverged",
        "overflowed",
        "errors",
        "clearance",
        "collision",
        "final_obs",
        "final_perceived",
        "reset_error",
        "final_views",
        "present",
        "leaving",
    )

    def __init__(
        self,
        obs,
        reward,
        terms,
        terminated,
        truncated,
        diverged,
        overflowed,
        errors,
        clearance,
        collision,
        final_obs,
        final_perceived,
        reset_error=None,
        final_views=None,
        present=None,
        leaving=None,
    ):
        self.obs, self.reward, self.terms = obs, reward, terms
        self.terminated, self.truncated = terminated, truncated
        #: ``(E,)``: a step overflowed or an AUV left the envelope (which terminates the episode,
        #: unless the batch was made with ``terminate_on_failure=False``)
        self.diverged = diverged
        #: whether some episode's step overflowed (it kept its last finite state)
        self.overflowed = overflowed
        self.errors, self.clearance, self.collision = errors, clearance, collision
        #: :class:`FinalObservations`, ``{episode: (N, size) observation}`` of the episodes that ended at
        #: this step, before restarting
        self.final_obs = final_obs
        #: :class:`FinalStates`: what those episodes' AUVs perceived in their final state (the state their
        #: final observation came from), for policies that must act on it (residual bootstrapping)
        self.final_perceived = final_perceived
        #: ``None``, or the :class:`ScenarioError` of the episodes that ended at this step and could not
        #: restart (no field could be drawn for them): they keep their final state, and the next
        #: ``step()`` raises it, changing nothing, until ``reset(episodes=...)`` restarts them
        self.reset_error = reset_error
        #: under a channel or a sonar, the :class:`~auv_env.world.knowledge.FleetViews` of those
        #: episodes' final states (rows in the order of ``final_perceived.episodes``); else ``None``
        self.final_views = final_views
        #: ``(E, N)`` bool: the AUVs in each fleet during this step (design section 20)
        self.present = present
        #: ``(E, N)`` bool: the agents that ended at this step: every agent of an ended episode, and
        #: under ``terminate="agent"`` one that failed, or was lost, alone
        self.leaving = leaving


def _event_settings(events) -> dict[str, np.ndarray]:
    """:class:`~auv_env.env.step.StepSettings`' event fields: a scenario's scheduled failures."""
    events = EventArrays.of(events)
    return {
        "event_t": events.t,
        "event_auv": events.auv,
        "event_kind": events.kind,
        "event_axis": events.axis,
    }


class BatchedFleet:
    """``n_episodes`` episodes of one scenario (or of a generated family), stepped as one batch.

    Args:
        scenario: a registered name (a file or a generated family such as ``"random_field"``), a TOML
            path, a ``Scenario``, or validated :class:`~auv_env.env.settings.EnvSettings` (which hold
            the scenario and every setting).
        n_episodes: ``E`` (>= 1).
        autoreset: restart the episodes that end inside the step (their last observation in
            ``StepResult.final_obs``). Without it an ended episode keeps its final state and every
            later ``step()`` raises, changing nothing, until ``reset(episodes=...)`` restarts it.
        terminate_on_failure: a collision or a divergence ends the episode (the env's rule); without
            it only the time limit does (``simulate`` runs every scenario to its end), and the step
            still reports them (``StepResult.diverged``, ``collision``).
        settings: the env settings (``max_cycles``, ``duration``, ``n_obstacle_observations``,
            ``sensing_range``, ``action_scale``, the reward weights and caps, ``random_field``), as
            :class:`~auv_env.env.parallel.AUVFormationParallelEnv` takes them
            (:class:`~auv_env.env.settings.EnvSettings`).

    ``step(actions (E, N, 6))`` takes normalised actions; ``step_wrench(wrench (E, N, 6))`` body
    wrenches (N m, N). ``reset(episodes, seeds)`` resets any subset. If an ending episode's new random
    field cannot be drawn, the step still completes (``StepResult.reset_error``), and every later step
    raises that error, changing nothing, until ``reset`` restarts the episode; a ``reset`` that cannot
    draw changes nothing either.
    """

    def __init__(
        self,
        scenario="random_field",
        n_episodes: int = 64,
        *,
        autoreset: bool = True,
        terminate_on_failure: bool = True,
        **settings,
    ) -> None:
        if not is_integer(n_episodes) or n_episodes < 1:
            raise ValueError(f"n_episodes must be an integer >= 1, got {n_episodes!r}")
        for name, flag in (("autoreset", autoreset), ("terminate_on_failure", terminate_on_failure)):
            if not isinstance(flag, bool):
                raise TypeError(f"{name} must be True or False, got {flag!r}")
        if not isinstance(scenario, EnvSettings):
            settings = EnvSettings.of(scenario, settings, "BatchedFleet")
        elif settings:
            raise TypeError(f"settings {sorted(settings)} given beside an EnvSettings; put them in it")
        else:
            settings = scenario
        self.settings = settings
        self.autoreset = autoreset
        self.max_cycles = settings.max_cycles
        self.n_episodes = int(n_episodes)
        self.weights = settings.weights
        #: The per-AUV spaces of ``auv_formation_v3`` (the same for every AUV).
        self.observation_space, self.action_space = settings.agent_spaces()
        self._random_field = settings.random_field
        self._sampler = None if self._random_field is None else FieldSampler.of(self._random_field)
        base = settings.scenario
        self.scenario = base
        self.n_auvs = base.n_auvs
        self.n_obstacles = len(base.obstacles)
        self._ctx = settings.context()
        self.layout = self._ctx.layout
        self._scale = settings.action_scales  # (N, 6)
        e, n, k = self.n_episodes, self.n_auvs, self.n_obstacles
        self.t = np.zeros(e)
        self.pose = np.broadcast_to(np.eye(4), (e, n, 4, 4)).copy()
        self.twist = np.zeros((e, n, 6))
        self.obstacle_center = np.zeros((e, k, 3))
        self.obstacle_velocity = np.zeros((e, k, 3))
        self.obstacle_radius = np.ones((e, k))
        self.steps = np.zeros(e, dtype=np.int64)
        #: ``(E, N)`` bool: the AUVs that have left their episode (a failure under ``terminate="agent"``
        #: or a scheduled loss: design section 20), until it restarts
        self.gone = np.zeros((e, n), dtype=np.bool_)
        #: ``(E, N)`` bool: the AUVs in each fleet at the last step (or reset)
        self.present = np.ones((e, n), dtype=np.bool_)
        self.current = np.zeros((e, 3))
        #: each episode's cruise (m/s, inertial): its fleet's mean velocity at reset, which the reward's
        #: progress term holds it to (:func:`~auv_env.env.core.cruise_shortfall`); a state placed by hand
        #: in ``pose`` and ``twist`` keeps the cruise of the last reset unless this is set too
        self.cruise = np.zeros((e, 3))
        self.perceived_pose = self.pose.copy()
        self.perceived_twist = self.twist.copy()
        self._initial = initial_state(base)
        # each episode's drawn field (a random family), from which its scenario is built when asked
        self._fields = None
        if self._sampler is not None:
            shapes = ((e, n, 3), (e, n), (e, k, 3), (e, k), (e, k, 3))
            self._fields = FieldDraw(*(np.zeros(shape) for shape in shapes), np.full(e, n, dtype=np.int64))
        self._last_obs: np.ndarray | None = None
        #: The :class:`~auv_env.env.core.FleetObservation` of the episodes the last :meth:`reset`
        #: restarted, in its order: their metrics, clearances and collisions at ``t = 0``.
        self.last_reset = None
        self._rngs = [seeding.np_random(None)[0] for _ in range(e)]
        self._typed_rngs = None  # the same generators as a numba typed list, built when first needed
        self._shared_rngs = None  # whether one generator serves several episodes (known when needed)
        self._started = False
        self._unrestarted_episodes = np.zeros(0, dtype=np.int64)
        self._unrestarted_cause: ScenarioError | None = None
        self._governor = Governor()
        share_with_torch()  # in a client's training loop: one thread each for torch and numba
        dist = base.disturbance
        kinds = base.kind_vehicles  # the vehicle tables, one row per kind of vehicle in the fleet
        #: ``(E, N)`` int64: each AUV's vehicle, an index into the scenario's ``kinds``
        self.vehicle_kind = np.broadcast_to(base.kind_index, (e, n)).copy()
        self.vehicle_kind.setflags(write=False)
        # a step's draws, per episode: the current's, then the sensing noise's (drawn inside the step)
        n_current = dist.CURRENT_DRAWS if dist.current_sigma else 0
        st = self._initial
        initial = (st.pose, st.twist, st.obstacle_center, st.obstacle_velocity, st.obstacle_radius)
        restart = self._random_field is None and autoreset  # one initial state: the step restarts them
        # a first observation drawn from nothing: without sensing noise, a channel or a sonar
        known_first = not (dist.noisy or base.informed)
        if restart and known_first:  # the step then knows a restarted episode's first observation
            first = observe(self._ctx, *(a[None] for a in initial)).obs[0]
        else:
            first = np.zeros((n, self.layout.size), dtype=np.float32)
        initial = (np.ascontiguousarray(a, dtype=np.float64) for a in initial)
        self._step_settings = StepSettings(
            scale=self._scale[[base.vehicle_names.index(name) for name in base.kinds]],
            saturation=np.array([v.saturation for v in kinds]),
            inertia=np.array([v.generalised_inertia for v in kinds]),
            inertia_inv=np.array([v.generalised_inertia_inv for v in kinds]),
            damping=np.array([v.damping for v in kinds]),
            damping_quadratic=np.array([v.damping_quadratic for v in kinds]),
            diagonal=np.array([bool(v.diagonal) for v in kinds]),
            physics_dt=float(base.physics_dt),
            substeps=int(base.substeps),
            control_dt=float(base.control_dt),
            noisy=bool(dist.noisy),
            noise_scales=dist.noise_scales,
            current_draws=n_current,
            max_cycles=int(self.max_cycles),
            max_angular_rate=float(MAX_ANGULAR_RATE),
            max_speed=float(MAX_SPEED),
            reward_weights=settings.reward_weights,
            wrench_actions=False,
            terminate=terminate_on_failure,
            terminate_agent=settings.terminate == "agent",
            # a generated family's events are its draws' (a size range: the AUVs beyond the drawn size,
            # lost from the start), which reset keeps in `gone`, so none apply to every episode
            **_event_settings(base.events if self._sampler is None else ()),
            restart=restart,
            restart_observed=restart and known_first,
            **dict(zip(("initial_pose", "initial_twist", "initial_centers", "initial_velocities",
                        "initial_radii"), initial, strict=True)),
            initial_obs=first,
            initial_gone=~self._present_at_start(),
        )  # fmt: skip
        self._wrench_settings = self._step_settings._replace(wrench_actions=True)
        #: the safety shield in the step (``shield=True``), and its status per AUV at the last step
        #: (:mod:`baselines.shield`: 0 untouched, 1 modified, 2 infeasible); ``None`` without it
        self.shield = None
        self.shield_status = None
        if settings.shield and base.informed:
            raise ValueError(
                "shield=True: the shield acts on every AUV's state and every obstacle, which a scenario "
                "with a [communication] channel or a [sonar] does not give its AUVs"
            )
        if settings.shield:
            from baselines.shield import Shield  # the package above this one, only when asked for

            self.shield = Shield(base, limit=self._scale)
        self._none_ended = (
            FinalObservations(np.zeros(0, dtype=np.int64), np.zeros((0, n, self.layout.size), np.float32)),
            FinalStates(
                np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros((0, n, 4, 4)), np.zeros((0, n, 6)),
                np.zeros((0, k, 3)), np.zeros((0, k, 3)), np.zeros((0, k)), np.zeros((0, 3)),
            ),
        )  # fmt: skip
        for a in (*self._none_ended[1]._arrays, self._none_ended[1]._t, self._none_ended[0]._obs):
            a.setflags(write=False)
        self._still_water = np.zeros((e, n, 3))  # the current a step holds without one (never written)
        # what each AUV knows under a channel or a sonar (design section 18); empty tables without
        n_draws = n_current + (n * dist.SENSING_DRAWS if dist.noisy else 0)
        self._info = InformSettings.of(base.communication, base.sonar, n, n_draws)
        #: per episode, what each AUV holds of the others and sees of the obstacles
        #: (:class:`~auv_env.world.knowledge.Knowledge`; empty without a channel or a sonar)
        self.knowledge = Knowledge.empty(e, n, k) if base.informed else Knowledge.empty(e, 0, 0)
        if base.informed:
            n_draws += self._info.draws(n, k)
        # the step's scratch; renewed() gives each step fresh arrays for what it hands over
        self._outputs = StepOutputs.empty(
            e, n, k, self.layout.size, n_draws, self.perceived_pose, self.perceived_twist, self.steps,
            self.gone,
        )  # fmt: skip

    @property
    def action_scale(self) -> np.ndarray:
        """``(6,)``: the wrench of a unit action (N m, N; ``(tau, u)`` order) of the fleet's vehicle.

        Raises:
            MixedFleetError: the fleet mixes vehicles (each AUV's scale is in :attr:`action_scales`).
        """
        self.scenario.vehicle  # noqa: B018 (raises for a mixed fleet)
        return self._scale[0].copy()

    @property
    def action_scales(self) -> np.ndarray:
        """``(N, 6)``: each AUV's wrench of a unit action (N m, N; ``(tau, u)`` order), its vehicle's."""
        return self._scale.copy()

    # ---- resets ------------------------------------------------------------------------------------
    def _check_episodes(self, episodes) -> np.ndarray:
        idx = np.arange(self.n_episodes) if episodes is None else np.asarray(episodes)
        if idx.dtype.kind not in "iu" or idx.ndim != 1:
            raise TypeError(f"episodes must be a 1-D array of episode indices, got {episodes!r}")
        bad = idx[(idx < 0) | (idx >= self.n_episodes)]
        if bad.size:
            raise IndexError(f"episode(s) {bad.tolist()} do not exist; there are {self.n_episodes}")
        if len(np.unique(idx)) != len(idx):
            raise ValueError(f"episodes must be distinct, got {np.asarray(episodes).tolist()}")
        return idx

    def reset(self, episodes=None, seeds=None, *, generators=None) -> np.ndarray:
        """Reset ``episodes`` (all by default), reseeding episode ``episodes[j]`` with ``seeds[j]`` if given,
        or giving it the NumPy generator ``generators[j]`` (used as it is, and drawn from).

        Returns the observations of all episodes, ``(E, N, size)`` (the others' last ones).
        """
        share_with_torch()  # torch may have been imported since construction
        idx = self._check_episodes(episodes)
        if seeds is not None and generators is not None:
            raise ValueError("give seeds or generators, not both")
        if generators is not None:
            generators = list(generators)
            if not all(isinstance(g, np.random.Generator) for g in generators):
                raise TypeError(f"generators must be numpy.random.Generator, got {generators!r}")
            if len(generators) != len(idx):
                raise ValueError(f"{len(generators)} generators for {len(idx)} episodes")
        if seeds is not None:
            if isinstance(seeds, (set, frozenset)):
                raise TypeError("seeds must be ordered (a list or an array): a set has no order")
            if is_integer(seeds):
                seeds = [int(seeds) + j for j in range(len(idx))]
            elif isinstance(seeds, (bool, str, bytes)) or not hasattr(seeds, "__len__"):
                raise TypeError(
                    f"seeds must be a non-negative int or one per episode reset, got {type(seeds).__name__} "
                    f"{seeds!r}"
                )
            seeds = list(seeds)
            if len(seeds) != len(idx):
                raise ValueError(f"{len(seeds)} seeds for {len(idx)} episodes")
            for s in seeds:
                if not is_integer(s) or s < 0:
                    raise ValueError(f"seeds must be non-negative ints, got {s!r}")
        # a random field that cannot be drawn leaves the generators as they were (a few, off the hot path)
        kept = {int(e): (self._rngs[e], self._rngs[e].bit_generator.state) for e in idx}
        given = [(g, g.bit_generator.state) for g in generators or ()]  # the caller's, drawn from too
        if seeds is not None:
            generators = [seeding.np_random(int(s))[0] for s in seeds]
        if generators is not None:
            for e, rng in zip(idx, generators, strict=True):
                self.set_generator(e, rng)
        try:
            self._reset_episodes(idx)
        except ScenarioError:
            for e, (rng, state) in kept.items():
                rng.bit_generator.state = state
                self.set_generator(e, rng)
            for rng, state in given:
                rng.bit_generator.state = state
            raise
        self._unrestarted_episodes = np.setdiff1d(self._unrestarted_episodes, idx)
        if self._last_obs is None:
            self._last_obs = np.zeros((self.n_episodes, self.n_auvs, self.layout.size), dtype=np.float32)
        elif not self._last_obs.flags.writeable:  # a step's obs, which its caller may still hold
            self._last_obs = self._last_obs.copy()
        self.last_reset = self._observe(idx)
        self._last_obs[idx] = self.last_reset.obs
        self._started = True
        return self._last_obs.copy()

    def _reset_episodes(self, idx: np.ndarray) -> None:
        """Put episodes ``idx`` at their initial states (drawing new fields, in order, when random)."""
        fixed = self._random_field is None
        if fixed:  # one scenario: one initial state, copied into every slot
            st = self._initial
            here = self._present_at_start()
        else:  # each from its episode's generator, in one compiled call
            draw = self._sampler.draw_many(self._generators(), idx)
            for kept, drawn in zip(self._fields, draw, strict=True):
                kept[idx] = drawn
            st = initial_state_of(draw)
            here = np.arange(self.n_auvs) < draw.size[:, None]  # a drawn size: the first AUVs
        rows = (st.pose, st.twist, st.obstacle_center, st.obstacle_velocity, st.obstacle_radius)
        initial = tuple(np.ascontiguousarray(a[None] if fixed else a, dtype=np.float64) for a in rows)
        restart_episodes(
            np.asarray(idx, dtype=np.int64), initial, self.t, self.steps, self.pose, self.twist,
            self.obstacle_center, self.obstacle_velocity, self.obstacle_radius,
        )  # fmt: skip
        self.cruise[idx] = fleet_cruise(self.pose[idx], self.twist[idx], here)
        self.gone[idx] = ~here  # those lost from the start never fly (nor leave)
        self.present = self.present.copy()  # a step's, which its caller may hold
        self.present[idx] = here
        self._reset_current(idx)

    def _present_at_start(self) -> np.ndarray:
        """``(N,)``: the AUVs in the fleet at ``t = 0`` (all but those lost by an event at 0) of the
        batch's scenario (a generated family's draws say their own: :meth:`_reset_episodes`)."""
        here = np.ones(self.n_auvs, dtype=np.bool_)
        for ev in self.scenario.events if self._sampler is None else ():
            if ev.kind == "lost" and ev.t <= EVENT_SLACK * self.scenario.control_dt:
                here[ev.auv] = False
        return here

    def episode_scenario(self, e: int) -> Scenario:
        """The scenario episode ``e`` flies: the drawn one for a generated family (built when asked
        for, from its field), else the batch's scenario."""
        if not (is_integer(e) and 0 <= e < self.n_episodes):
            raise IndexError(f"episode {e!r} does not exist; there are {self.n_episodes}")
        if self._fields is None:
            return self.scenario
        if not self._started:
            raise RuntimeError("episode_scenario() before reset(): the fields are drawn at reset")
        args = self._random_field
        tables = {key: args[key] for key in SCENARIO_ARGUMENTS if key in args}
        field = FieldDraw(*(a[e] for a in self._fields))
        return scenario_from_dict(self._sampler.scenario_dict(field, **tables))

    def _reset_current(self, idx: np.ndarray) -> None:
        """The current of episodes ``idx``, just restarted (the step restarts the rest itself)."""
        self.current[idx] = self.scenario.disturbance.current

    def generator(self, e: int) -> np.random.Generator:
        """Episode ``e``'s generator (its random fields, current and sensing noise), drawn from in place."""
        return self._rngs[e]

    def set_generator(self, e: int, rng: np.random.Generator) -> None:
        """Give episode ``e`` the generator ``rng`` (a ``TypeError`` for anything else, changing nothing)."""
        if not isinstance(rng, np.random.Generator):  # what the compiled step draws from
            raise TypeError(
                f"an episode's generator must be a numpy.random.Generator, got {type(rng).__name__}"
            )
        if self._typed_rngs is not None:
            self._typed_rngs[e] = rng
        self._rngs[e] = rng
        self._shared_rngs = None

    def _generators_shared(self) -> bool:
        """Whether one generator serves several episodes (their draws must then keep episode order)."""
        if getattr(self, "_shared_rngs", None) is None:  # (absent from a fleet pickled by 0.21.0)
            self._shared_rngs = len({id(g) for g in self._rngs}) < len(self._rngs)
        return self._shared_rngs

    def _generators(self) -> numba.typed.List:
        """The episodes' generators (the same objects) as a list compiled code takes in one call."""
        if self._typed_rngs is None:
            self._typed_rngs = numba.typed.List(self._rngs)
        return self._typed_rngs

    def _normals(self, episodes: np.ndarray, count: int) -> np.ndarray:
        """``(len(episodes), count)`` standard normals, each row from its episode's generator."""
        out = np.empty((len(episodes), count))
        draw_normals(self._generators(), np.asarray(episodes, dtype=np.int64), out)
        return out

    def __getstate__(self):
        return {**self.__dict__, "_typed_rngs": None}  # rebuilt from _rngs when needed

    def state(self, e: int) -> FleetState:
        """Episode ``e``'s exact state (copies), with the AUVs present in it."""
        return FleetState(
            self.t[e],
            self.pose[e],
            self.twist[e],
            self.obstacle_center[e],
            self.obstacle_velocity[e],
            self.obstacle_radius[e],
            self.current[e],
            self.present[e],
        ).copy()

    def perceived_state(self, e: int) -> FleetState:
        """Episode ``e``'s state as its last observation perceived it (with the sensing noise)."""
        if not self.scenario.disturbance.noisy:
            return self.state(e)
        return self.state(e)._replace(
            pose=self.perceived_pose[e].copy(), twist=self.perceived_twist[e].copy()
        )

    def perceived_states(self) -> FleetState:
        """Every episode's state as its last observation perceived it: one ``FleetState`` of ``(E,
        ...)`` arrays (copies: editing them cannot reach the batch)."""
        noisy = self.scenario.disturbance.noisy
        return FleetState(
            self.t.copy(),
            (self.perceived_pose if noisy else self.pose).copy(),
            (self.perceived_twist if noisy else self.twist).copy(),
            self.obstacle_center.copy(),
            self.obstacle_velocity.copy(),
            self.obstacle_radius.copy(),
            self.current.copy(),
            self.present.copy(),
        )

    def perceived_views(self) -> FleetViews | None:
        """Each AUV's own view of the fleet and the obstacles in every episode (copies), under a
        channel or a sonar (:class:`~auv_env.world.knowledge.FleetViews`); ``None`` without them (every
        AUV then knows the shared :meth:`perceived_states`)."""
        if not self.scenario.informed:
            return None
        return self._views_of(slice(None))

    def _views_of(self, idx) -> FleetViews:
        """The views of episodes ``idx`` (an index array or a slice), copied: only those rows."""
        kn = self.knowledge
        return FleetViews(*(np.array(a[idx]) for a in (
            self.t, kn.pose, kn.twist, kn.stamp, kn.sent, kn.obstacle_center, kn.obstacle_seen,
        )))  # fmt: skip

    # ---- stepping ----------------------------------------------------------------------------------
    def _observe(self, idx: np.ndarray):
        """Observe episodes ``idx`` (just reset) as they perceive themselves, drawing their sensing noise
        (then their channel's and sonar's draws) from their generators; a step observes inside its
        compiled call instead."""
        pose, twist = self.pose[idx], self.twist[idx]
        seen_pose = seen_twist = None
        dist = self.scenario.disturbance
        if dist.noisy:
            normals = self._normals(idx, self.n_auvs * dist.SENSING_DRAWS)
            seen_pose, seen_twist = dist.perceive(pose, twist, normals.reshape(len(idx), self.n_auvs, -1))
            self.perceived_pose[idx], self.perceived_twist[idx] = seen_pose, seen_twist
        know = t = None
        if self.scenario.informed:
            info = self._info
            n_channel = info.sonar_start - info.channel_start
            normals = self._normals(idx, info.draws(self.n_auvs, self.n_obstacles))
            own = (self.perceived_pose, self.perceived_twist) if dist.noisy else (self.pose, self.twist)
            inform_reset(
                np.asarray(idx, dtype=np.int64), self.t, float(self.scenario.control_dt), self.pose,
                self.twist,
                *own, self.obstacle_center, self.obstacle_radius, normals,
                info._replace(channel_start=0, sonar_start=n_channel), self.knowledge,
            )  # fmt: skip
            know, t = Knowledge(*(a[idx] for a in self.knowledge)), self.t[idx]
        return observe(
            self._ctx,
            pose,
            twist,
            self.obstacle_center[idx],
            self.obstacle_velocity[idx],
            self.obstacle_radius[idx],
            seen_pose,
            seen_twist,
            know,
            t,
            self.present[idx],
        )

    def _checked(self, actions) -> np.ndarray:
        """``actions`` as the step kernel takes them (float32 or float64, C order); a clear error, and
        nothing changed, for a wrong dtype or shape (non-finite entries: :meth:`_bad_actions`)."""
        a = np.asarray(actions)
        if a.dtype.kind != "f":
            raise TypeError(
                f"actions must be a float array of shape {(self.n_episodes, self.n_auvs, 6)}, "
                f"got dtype {a.dtype}"
            )
        if a.shape != (self.n_episodes, self.n_auvs, 6):
            raise ValueError(f"actions must have shape {(self.n_episodes, self.n_auvs, 6)}, got {a.shape}")
        if a.dtype not in (np.float32, np.float64):  # float16, longdouble: what the kernel is compiled for
            a = a.astype(np.float64)
        return np.ascontiguousarray(a)

    @staticmethod
    def _bad_actions(actions: np.ndarray) -> ValueError:
        bad = np.flatnonzero(~np.isfinite(actions).all(axis=(1, 2)))
        return ValueError(f"actions of episode(s) {bad.tolist()} have non-finite entries")

    def _unrestarted(self, episodes: np.ndarray, cause: ScenarioError | None) -> Exception:
        """Remember that ``episodes`` ended and did not restart (``cause``: the error of a field that
        could not be drawn, ``None`` without auto-reset); returns the error steps now raise."""
        self._unrestarted_episodes = np.union1d(self._unrestarted_episodes, episodes)
        self._unrestarted_cause = cause
        return self._unrestarted_error()

    def _unrestarted_error(self) -> Exception:
        ended = self._unrestarted_episodes.tolist()
        if self._unrestarted_cause is None:
            return RuntimeError(
                f"episode(s) {ended} have ended (autoreset=False): reset them with reset(episodes=...) "
                "before the next step"
            )
        return ScenarioError(
            f"episode(s) {ended} ended and could not restart: {self._unrestarted_cause}; restart them "
            "with reset(episodes=..., seeds=...) first"
        )

    def step(self, actions) -> StepResult:
        """Advance every episode by one control step under ``actions (E, N, 6)`` (normalised, clipped
        to [-1, 1], times :attr:`action_scale`, saturated at the vehicle's limits).

        With ``AUV_ENV_THREADS`` unset, each step runs the parallel or the serial kernels, whichever
        its :class:`~auv_env.threads.Governor` measured faster lately (the same numbers either way)."""
        if self.shield is not None:  # the shield acts on the wrench the action asks for
            return self.step_wrench(np.clip(self._checked(actions), -1.0, 1.0) * self._scale)
        if self.n_episodes < PARALLEL_EPISODES:  # always the serial kernels: nothing to choose
            return self._step(actions, self._step_settings)
        with self._governor.step():
            return self._step(actions, self._step_settings)

    def step_wrench(self, wrench) -> StepResult:
        """:meth:`step` under body wrenches ``(E, N, 6)`` (N m, N; ``(tau, u)`` order), saturated at the
        vehicle's limits, neither clipped nor scaled: what scripted controllers command. The control
        reward charges the applied wrench over ``action_scale``, clipped to [-1, 1] as an action is (so
        a step costs at most what a normalised one can). With the shield, the shielded wrench is applied
        (and charged)."""
        if self.shield is not None:
            wrench = self._shielded(self._checked(wrench))
        if self.n_episodes < PARALLEL_EPISODES:
            return self._step(wrench, self._wrench_settings)
        with self._governor.step():
            return self._step(wrench, self._wrench_settings)

    def _shielded(self, wrench: np.ndarray) -> np.ndarray:
        """The shield's wrench on what the AUVs perceive (their last perceived poses and twists) and
        the obstacles; refuses (before anything changes) a step the batch would refuse."""
        if not self._started:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._unrestarted_episodes.size:
            raise self._unrestarted_error()
        if not np.isfinite(wrench).all():
            raise self._bad_actions(wrench)
        noisy = self.scenario.disturbance.noisy  # without noise the perceived arrays are not kept
        shielded, self.shield_status = self.shield(
            self.perceived_pose if noisy else self.pose, self.perceived_twist if noisy else self.twist,
            wrench, self.obstacle_center, self.obstacle_velocity, self.obstacle_radius,
        )  # fmt: skip
        # within the action scale, as a normalised action would be: an infeasible shield's barrier-only
        # wrench may exceed it, and an evaluation's contender is clipped there too
        return np.clip(shielded, -self._scale, self._scale, out=shielded)

    def _step(self, actions, cfg: StepSettings) -> StepResult:
        if not self._started:
            raise RuntimeError("step() before reset(): call reset() first")
        if self._unrestarted_episodes.size:  # before anything changes
            raise self._unrestarted_error()
        actions = self._checked(actions)
        dist = self.scenario.disturbance
        held = self._still_water  # the current, per AUV, held over the step
        if dist.has_current:
            held = np.repeat(self.current[:, None, :], self.n_auvs, axis=1)
        inputs = StepInputs(
            actions, self.t, self.pose, self.twist, held, self.obstacle_center, self.obstacle_velocity,
            self.obstacle_radius, self.cruise, self.vehicle_kind,
        )  # fmt: skip
        out = self._outputs.renewed(self.perceived_pose, self.perceived_twist, self.steps, self.gone)
        seen = ObservationBuffers.empty(self.n_episodes, self.n_auvs, self.layout.size)
        rngs, ctx = self._generators(), self._ctx.arrays
        status, n_done = step_batch(
            inputs, rngs, cfg, ctx, self._info, self.knowledge, out, seen, self._generators_shared()
        )
        if status == STATUS_BAD_ACTIONS:  # refused before anything changed, the generators' draws included
            raise self._bad_actions(actions)
        if status == STATUS_BAD_INPUT:
            raise ValueError("the batch's state (pose, twist or current) is not finite; reset the episodes")
        self.t, self.pose, self.twist, self.obstacle_center = out.t, out.pose, out.twist, out.centers
        self.present = out.present.copy()  # restarted episodes below: back to their start
        n_current = cfg.current_draws
        if n_current:  # a Gauss-Markov current takes its step
            normals = out.draws[:, :n_current]
            self.current = dist.next_current(self.current, self.scenario.control_dt, normals)
        done = out.done[:n_done].copy()
        obs = seen.obs
        if n_done:
            final = FinalObservations(done, out.final_obs[:n_done].copy())  # the final rows are scratch
            final_perceived = FinalStates(
                done,
                out.final_t[:n_done].copy(),
                out.final_pose[:n_done].copy(),
                out.final_twist[:n_done].copy(),
                out.final_centers[:n_done].copy(),
                out.final_velocities[:n_done].copy(),
                out.final_radii[:n_done].copy(),
                self.current[done],
            )
        else:  # most steps: the empty mappings, which nothing can change
            final, final_perceived = self._none_ended
        final_views = None
        if n_done and self.scenario.informed:  # before their restart relaunches what they know
            final_views = self._views_of(done)._replace(t=out.final_t[:n_done].copy())
        reset_error = None
        if n_done and not self.autoreset:  # they stay as they ended until reset
            self._unrestarted(done, None)
        elif n_done and cfg.restart:  # restarted in the step, all but the current
            self.present[done] = self._present_at_start()
            self._reset_current(done)
            if not cfg.restart_observed:  # sensing noise: drawn here, after the step's
                obs[done] = self._observe(done).obs
        elif n_done:  # new fields for them, and their first observations
            try:
                self._reset_episodes(done)
            except ScenarioError as err:  # no field for them: this step stands, the next one refuses
                reset_error = self._unrestarted(done, err)
            else:
                obs[done] = self._observe(done).obs
        obs.setflags(write=False)  # shared with the caller without a copy: editing it is an error
        self._last_obs = obs
        return StepResult(
            obs,
            out.reward,
            out.terms,
            out.terminated,
            out.truncated,
            out.diverged,
            status == STATUS_OVERFLOW,
            seen.errors,
            seen.clearance,
            seen.collision,
            final,
            final_perceived,
            reset_error,
            final_views,
            out.present,
            out.leaving,
        )
