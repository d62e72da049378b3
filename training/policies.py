"""An SB3 actor-critic policy with layer normalisation after every hidden linear layer.

Layer normalisation keeps each hidden layer's activations at zero mean and unit spread whatever the
input's scale, a common fix for PPO networks fed inputs of very different sizes (here: metres,
radians, accelerations and 0/1 flags in one vector). Selected by ``[policy] layer_norm = true``; a
saved model names this class, so it loads with plain ``PPO.load``.
"""

from __future__ import annotations

from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

__all__ = ["LayerNormPolicy"]


def _normalised(net: nn.Sequential) -> nn.Sequential:
    layers: list[nn.Module] = []
    for layer in net:
        layers.append(layer)
        if isinstance(layer, nn.Linear):
            layers.append(nn.LayerNorm(layer.out_features))
    return nn.Sequential(*layers)


class LayerNormExtractor(MlpExtractor):
    """SB3's ``MlpExtractor`` with a ``LayerNorm`` between every linear layer and its activation."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.policy_net = _normalised(self.policy_net)
        self.value_net = _normalised(self.value_net)


class LayerNormPolicy(ActorCriticPolicy):
    """``MlpPolicy`` with :class:`LayerNormExtractor`."""

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = LayerNormExtractor(
            self.features_dim, net_arch=self.net_arch, activation_fn=self.activation_fn, device=self.device
        )
