"""``auv_formation_v3`` as a PettingZoo environment module (``env``, ``parallel_env``, ``raw_env``).

The environment is parallel-native (:class:`auv_env.env.parallel.AUVFormationParallelEnv`); the AEC
forms are PettingZoo's conversion of it: ``raw_env`` the bare conversion, ``env`` with PettingZoo's
order-enforcing wrapper, as every PettingZoo module ships them. Keyword arguments are the ParallelEnv's
(``scenario``, ``max_cycles``, ``render_mode``, ...).
"""

from pettingzoo.utils.conversions import parallel_to_aec, parallel_to_aec_wrapper

from auv_env.env.parallel import AUVFormationParallelEnv

__all__ = ["env", "parallel_env", "raw_env"]


def parallel_env(**kwargs) -> AUVFormationParallelEnv:
    """The ParallelEnv."""
    return AUVFormationParallelEnv(**kwargs)


def raw_env(**kwargs):
    """The AEC conversion, unwrapped."""
    return parallel_to_aec_wrapper(parallel_env(**kwargs))


def env(**kwargs):
    """The AEC conversion with PettingZoo's order-enforcing wrapper."""
    return parallel_to_aec(parallel_env(**kwargs))
