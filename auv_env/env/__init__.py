"""The environments: ``auv_formation_v3`` (PettingZoo ParallelEnv) and ``AUVFormation-v3`` (Gymnasium)."""

from auv_env.env.observation import ObservationLayout, unpack_observation
from auv_env.env.parallel import AUVFormationParallelEnv, parallel_env

__all__ = ["AUVFormationParallelEnv", "ObservationLayout", "parallel_env", "unpack_observation"]
