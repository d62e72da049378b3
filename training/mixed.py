"""Domain randomisation over scenarios: one SB3 ``VecEnv`` made of several :class:`ResidualVecEnv` parts.

Each part is a batch of one scenario (a disturbed field, the same field in still water, a half-strength
disturbance...), all with one observation layout and one :class:`~training.residual.ResidualSpec`, so a
single policy trains on all of them at once: the rows of part ``k`` follow those of part ``k - 1``.
Every step runs every part; a part whose vehicle differs gets the same physical residual when the spec's
units are accelerations.
"""

from __future__ import annotations

import numpy as np

from training.protocol import PART_SEED_STRIDE
from training.residual import ResidualSpec, ResidualVecEnv
from training.vec_env import InProcessVecEnv

__all__ = ["MixedVecEnv", "StepSummary"]


class StepSummary:
    """The fleet metrics of one step of every part (what the training callback logs), concatenated
    over the parts' episodes: ``errors (E, 3)``, ``clearance (E, N)``, ``collision (E, N)``,
    ``terminated (E,)``, ``truncated (E,)``; parts of fewer AUVs are padded to the largest ``N``
    (clearance ``inf``, no collision)."""

    def __init__(self, steps) -> None:
        n = max(s.clearance.shape[1] for s in steps)
        for key in ("errors", "terminated", "truncated"):
            setattr(self, key, np.concatenate([getattr(s, key) for s in steps]))
        for key, fill in (("clearance", np.inf), ("collision", False)):
            padded = [np.pad(getattr(s, key), ((0, 0), (0, n - s.clearance.shape[1])), constant_values=fill)
                      for s in steps]  # fmt: skip
            setattr(self, key, np.concatenate(padded))


class MixedVecEnv(InProcessVecEnv):
    """The parts' environments side by side (see the module docstring)."""

    def __init__(self, parts: list[ResidualVecEnv]) -> None:
        if not parts:
            raise ValueError("a mixed env needs at least one part")
        first = parts[0]
        for k, part in enumerate(parts[1:], start=1):
            if part.observation_space.shape != first.observation_space.shape:
                raise ValueError(
                    f"mix part {k} ({part.fleet.scenario.name}) observes {part.observation_space.shape[0]} "
                    f"entries, the first part {first.observation_space.shape[0]}: the parts need one "
                    "fleet size and obstacle-observation count"
                )
            if part.residual_spec != first.residual_spec:
                raise ValueError(f"mix part {k} has another residual spec than the first part")
        self.parts = parts
        self.render_mode = None
        self._bounds = np.cumsum([0] + [p.num_envs for p in parts])
        super().__init__(int(self._bounds[-1]), first.observation_space, first.action_space)

    @property
    def residual_spec(self) -> ResidualSpec:
        return self.parts[0].residual_spec

    @property
    def fleet_step(self) -> StepSummary:
        return StepSummary([p.fleet_step for p in self.parts])

    def seed(self, seed=None):
        out = []
        for k, part in enumerate(self.parts):
            out += part.seed(None if seed is None else int(seed) + k * PART_SEED_STRIDE)
        return out

    def reset(self):
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return np.concatenate([p.reset() for p in self.parts])

    def calibrate(self, steps: int) -> ResidualSpec:
        """:meth:`ResidualVecEnv.calibrate` over every part's frames together: one normalisation."""
        frames = np.concatenate([p.base_frames(steps) for p in self.parts])
        for part in self.parts:
            part.normalise_with(frames)
        return self.residual_spec

    def step_async(self, actions) -> None:
        a = np.asarray(actions)
        if a.shape != (self.num_envs, 6):
            raise ValueError(f"residual actions must have shape {(self.num_envs, 6)}, got {a.shape}")
        for part, lo, hi in zip(self.parts, self._bounds[:-1], self._bounds[1:], strict=True):
            part.step_async(a[lo:hi])

    def step_wait(self):
        outs = [p.step_wait() for p in self.parts]
        obs = np.concatenate([o[0] for o in outs])
        rewards = np.concatenate([o[1] for o in outs])
        dones = np.concatenate([o[2] for o in outs])
        infos = [info for o in outs for info in o[3]]
        return obs, rewards, dones, infos
