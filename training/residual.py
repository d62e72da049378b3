"""Residual RL on top of the paper's controller (after Silver et al. 2018, "Residual policy learning").

``ResidualVecEnv`` wraps :class:`~training.vec_env.AUVFormationVecEnv`. Every step, the reference
policy (:class:`~baselines.ConsensusGyroPolicy`, batched over the episodes, each on what it perceives)
proposes a normalised base action ``b`` for every AUV; the learner's action is a residual ``r`` and the
applied action is ``clip(b + beta * r, -1, 1)``. The learner only ever sees and stores ``r``: its
observation is the AUV's observation with ``b`` appended (6 more entries). With ``r = 0`` the fleet
flies exactly the reference policy (tested against ``auv_env.simulate``).

``plain=True`` drops the base (applied action ``= r``, no ``b`` in the observation) so the same command
line trains plain PPO for comparison.
"""

from __future__ import annotations

import gymnasium
import numpy as np

from baselines import ConsensusGyroPolicy, ControllerMemory
from training.vec_env import AUVFormationVecEnv, InProcessVecEnv

__all__ = ["ResidualVecEnv"]


class ResidualVecEnv(InProcessVecEnv):
    """``n_episodes * N`` AUV environments acting ``clip(base + beta * residual)``.

    Args:
        scenario, n_episodes, **kwargs: as for :class:`AUVFormationVecEnv`.
        beta: scale of the residual (0 < beta); 1 lets the residual span the whole action range.
        plain: no base policy (plain RL on the same environments).
    """

    def __init__(
        self,
        scenario="random_field",
        n_episodes: int = 16,
        *,
        beta: float = 0.5,
        plain: bool = False,
        **kwargs,
    ) -> None:
        if not (isinstance(beta, (int, float)) and np.isfinite(beta) and beta > 0):
            raise ValueError(f"beta must be a positive number, got {beta!r}")
        self.inner = AUVFormationVecEnv(scenario, n_episodes, **kwargs)
        self.beta = float(beta)
        self.plain = bool(plain)
        space = self.inner.observation_space
        extra = 0 if plain else 6
        obs_space = gymnasium.spaces.Box(-np.inf, np.inf, (space.shape[0] + extra,), np.float32)
        self.render_mode = None
        super().__init__(self.inner.num_envs, obs_space, self.inner.action_space)
        fleet = self.inner.fleet
        # one controller for every episode (they share the scenario's settings), its memory batched
        self._policy = None if plain else ConsensusGyroPolicy(fleet.scenario)
        self._memory = ControllerMemory.initial(fleet.n_auvs, fleet.n_episodes)
        self._scale = fleet.action_scale
        self._base = np.zeros((fleet.n_episodes, fleet.n_auvs, 6))
        self._residual: np.ndarray | None = None

    @property
    def fleet(self):
        return self.inner.fleet

    @property
    def fleet_step(self):
        """The batch's last :class:`~auv_env.env.batched.StepResult` (metrics for logging)."""
        return self.inner.last_step

    def _base_actions(self) -> None:
        """The reference policy's normalised actions for every episode, from what each perceives: one
        batched call that advances every episode's controller memory."""
        if self.plain:
            return
        wrench, self._memory = self._policy.act_batch(self.fleet.perceived_states(), self._memory)
        self._base = self._normalised(wrench)

    def _normalised(self, wrench: np.ndarray) -> np.ndarray:
        """A wrench ``(N, 6)`` as the env's normalised action, clipped to [-1, 1]."""
        return np.clip(wrench / self._scale, -1.0, 1.0)

    def _with_base(self, obs: np.ndarray) -> np.ndarray:
        if self.plain:
            return obs
        return np.concatenate([obs, self._base.reshape(self.num_envs, 6).astype(np.float32)], axis=1)

    def reset(self):
        obs = self.inner.reset()
        self._memory = ControllerMemory.initial(self.fleet.n_auvs, self.fleet.n_episodes)
        self._base_actions()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._with_base(obs)

    def seed(self, seed=None):
        return self.inner.seed(seed)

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
        residual = np.clip(self._residual.reshape(self._base.shape), -1.0, 1.0)
        self._residual = None
        applied = residual if self.plain else np.clip(self._base + self.beta * residual, -1.0, 1.0)
        self.inner.step_async(applied.reshape(self.num_envs, 6))
        obs, rewards, dones, infos = self.inner.step_wait()
        n = self.fleet.n_auvs
        if not self.plain:
            final = self.inner.last_step.final_perceived
            if len(final):
                # PPO bootstraps truncated episodes from the terminal observation: its base is the
                # controller's action for the final state, asked without advancing its twins
                ended = final.episodes
                rows = ControllerMemory(*(a[ended] for a in self._memory))
                base = self._normalised(self._policy.act_batch(final.batch(), rows)[0]).astype(np.float32)
                for j, e in enumerate(ended):
                    for i in range(n):
                        info = infos[e * n + i]
                        info["terminal_observation"] = np.concatenate(
                            [info["terminal_observation"], base[j, i]]
                        )
                self._memory = self._memory.restarted(
                    ended
                )  # the episodes restarted: so do their controllers
            self._base_actions()
        return self._with_base(obs), rewards, dones, infos
