"""A permutation-invariant features extractor (DeepSets) for one residual that serves every fleet size.

The residual's input is ``history`` frames, newest first; a frame is the env's observation (design
section 21's ``max_neighbours`` layout: ``D`` neighbour slots, ``M`` obstacle slots, each with a presence
flag) followed by the base action and the gate (:class:`~training.residual.ResidualAdapter`), all
normalised entry by entry. The extractor splits every frame into tokens:

* **own** (one per frame): own twist, slot error, base action and gate, concatenated over the frames
  and encoded by an MLP;
* **neighbours** (``D`` per frame): ``X_ik``, ``e_ik``, the presence flag and, under a channel, the age,
  plus a one-hot of the frame's age in the stack; encoded by one shared MLP ``phi``;
* **obstacles** (``M`` per frame): ``d``, relative velocity and presence, plus the frame one-hot;
  encoded by another shared MLP.

Each token set is pooled by its masked mean and masked max over the tokens that are present (an absent
slot, padding included, contributes nothing: a set with no member pools to zero). The features are
``[own, mean_nb, max_nb, mean_ob, max_ob]``. Reordering the slots changes nothing (tested), and the
network's size does not depend on ``D`` or ``M`` beyond the index tables, so a model trained with
``max_neighbours = 4`` reads any fleet of any size through its 4 nearest neighbours.

Written here rather than taken from a library: SB3 ships MLP, CNN and dict extractors only, and
BenchMARL's and TorchRL's DeepSets pool over agents, not over the tokens of one agent's observation.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from auv_env.env.observation import NEIGHBOUR_SIZE, OBSTACLE_SIZE, ObservationLayout
from training.residual import CLIP_SIGMAS

__all__ = ["FleetSetExtractor", "set_extractor_kwargs"]

#: The ``[policy] extractor`` value that selects this extractor.
NAME = "sets"


def set_extractor_kwargs(layout: ObservationLayout, base_size: int, history: int, spec) -> dict:
    """The extractor's keyword arguments (plain numbers and lists: SB3 stores them with the model) for
    an env observation ``layout``, ``base_size`` frame entries after it, a ``history`` of frames and the
    residual spec's normalisation (``obs_mean``/``obs_std``, or ``None``), from which each presence
    flag's threshold follows."""
    frame = layout.size + base_size
    thresholds = [_threshold(spec, int(i)) for i in np.concatenate(_flags(layout))]
    return {
        "n_neighbours": int(layout.n_neighbours),
        "n_obstacles": int(layout.n_obstacles),
        "ages": bool(layout.ages),
        "base_size": int(base_size),
        "history": int(history),
        "frame_size": int(frame),
        "thresholds": thresholds,
    }


def _flags(layout: ObservationLayout) -> tuple[np.ndarray, np.ndarray]:
    """The frame indices of the neighbour slots' and the obstacle slots' presence flags (each slot's last
    entry)."""
    nb = layout.neighbours_start + NEIGHBOUR_SIZE * np.arange(layout.n_neighbours) + NEIGHBOUR_SIZE - 1
    ob = layout.obstacles_start + OBSTACLE_SIZE * np.arange(layout.n_obstacles) + OBSTACLE_SIZE - 1
    return nb, ob


def _threshold(spec, i: int) -> float:
    """The normalised value between a flag's 0 and 1 after normalisation and its clip (a flag seldom set
    can have its 1 clipped at 10 sigma: the midpoint of the clipped values still splits them)."""
    if spec is None or spec.obs_mean is None:
        return 0.5
    mean, std = float(spec.obs_mean[i]), float(spec.obs_std[i])
    zero, one = (np.clip((v - mean) / std, -CLIP_SIGMAS, CLIP_SIGMAS) for v in (0.0, 1.0))
    return float((zero + one) / 2)


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.ReLU()]
    return nn.Sequential(*layers)


class FleetSetExtractor(BaseFeaturesExtractor):
    """See the module docstring. ``width`` is every encoder's hidden and output size."""

    def __init__(
        self,
        observation_space: spaces.Box,
        *,
        n_neighbours: int,
        n_obstacles: int,
        ages: bool,
        base_size: int,
        history: int,
        frame_size: int,
        thresholds: list[float],
        width: int = 64,
    ) -> None:
        if observation_space.shape != (frame_size * history,):
            raise ValueError(
                f"the set extractor reads {history} frames of {frame_size} entries, but the observation "
                f"space is {observation_space.shape}"
            )
        if len(thresholds) != n_neighbours + n_obstacles:
            raise ValueError(
                f"expected {n_neighbours + n_obstacles} presence thresholds, got {len(thresholds)}"
            )
        super().__init__(observation_space, features_dim=5 * width)
        layout = ObservationLayout(n_neighbours, n_obstacles, ages)
        frames = np.arange(history)[:, None] * frame_size
        own = np.r_[0:6, layout.slot_error_start : layout.slot_error_start + 6, layout.size : frame_size]
        nb = (
            layout.neighbours_start
            + NEIGHBOUR_SIZE * np.arange(n_neighbours)[:, None]
            + np.arange(NEIGHBOUR_SIZE)
        )
        if ages:
            nb = np.concatenate([nb, layout.ages_start + np.arange(n_neighbours)[:, None]], axis=1)
        ob = (
            layout.obstacles_start
            + OBSTACLE_SIZE * np.arange(n_obstacles)[:, None]
            + np.arange(OBSTACLE_SIZE)
        )
        nb_flag, ob_flag = _flags(layout)
        # index tables into the flat input, (history * slots, token size), frame by frame
        self.register_buffer("own_index", torch.as_tensor((frames + own).reshape(-1)), persistent=False)
        for name, idx in (("nb_index", nb), ("ob_index", ob)):
            table = (frames[:, :, None] + idx[None]).reshape(-1, idx.shape[1])
            self.register_buffer(name, torch.as_tensor(table), persistent=False)
        for name, flag in (("nb_flag", nb_flag), ("ob_flag", ob_flag)):
            self.register_buffer(name, torch.as_tensor((frames + flag).reshape(-1)), persistent=False)
        limits = torch.as_tensor(thresholds, dtype=torch.float32)
        self.register_buffer("nb_threshold", limits[:n_neighbours].repeat(history), persistent=False)
        self.register_buffer("ob_threshold", limits[n_neighbours:].repeat(history), persistent=False)
        age = torch.eye(history)
        self.register_buffer("nb_age", age.repeat_interleave(n_neighbours, 0), persistent=False)
        self.register_buffer("ob_age", age.repeat_interleave(n_obstacles, 0), persistent=False)
        self.own = _mlp([len(own) * history, width, width])
        self.neighbour = _mlp([nb.shape[1] + history, width, width])
        self.obstacle = _mlp([ob.shape[1] + history, width, width])
        self.width = width

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        own = self.own(observations[:, self.own_index])
        nb = self._pooled(
            observations, self.nb_index, self.nb_flag, self.nb_threshold, self.nb_age, self.neighbour
        )
        ob = self._pooled(
            observations, self.ob_index, self.ob_flag, self.ob_threshold, self.ob_age, self.obstacle
        )
        return torch.cat([own, nb, ob], dim=1)

    def _pooled(self, x, index, flag, threshold, age, encoder) -> torch.Tensor:
        """Masked mean and max of ``encoder`` over the tokens ``x[:, index]`` whose flag is set."""
        batch = x.shape[0]
        if index.shape[0] == 0:
            return x.new_zeros(batch, 2 * self.width)
        tokens = torch.cat([x[:, index], age.expand(batch, -1, -1)], dim=2)
        encoded = encoder(tokens)  # (B, T, width)
        present = (x[:, flag] > threshold).unsqueeze(-1)  # (B, T, 1)
        weights = present.float()
        count = weights.sum(dim=1)
        mean = (encoded * weights).sum(dim=1) / count.clamp(min=1.0)
        top = encoded.masked_fill(~present, float("-inf")).amax(dim=1)
        top = torch.where(count > 0, top, torch.zeros_like(top))
        return torch.cat([mean, top], dim=1)
