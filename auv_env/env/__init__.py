"""The environments: ``auv_formation_v2`` (PettingZoo ParallelEnv) and ``AUVFormation-v2`` (Gymnasium)."""

from auv_env.env.observation import ObservationLayout, unpack_observation
from auv_env.env.parallel import AUVFormationParallelEnv, parallel_env

__all__ = ["AUVFormationParallelEnv", "ObservationLayout", "parallel_env", "unpack_observation"]
