"""auv-env: multi-AUV formation control and gyroscopic obstacle avoidance on SE(3).

Public surface (SPEC section 11)::

    import auv_env
    scn = auv_env.load_scenario("multi_obstacle")           # or a path to a .toml file
    env = auv_env.parallel_env(scenario=scn, render_mode=None)   # PettingZoo ParallelEnv
    rollout = auv_env.simulate(scn, policy="consensus_gyro", duration=50.0)
    gymnasium.make("auv_env/AUVFormation-v0", scenario="multi_obstacle")   # centralised Gymnasium env
"""

from auv_env.sim import Rollout, simulate
from auv_env.world.scenario import ControllerConfig, Scenario, ScenarioError, builtin_scenarios, load_scenario
from auv_env.world.state import FleetState

__version__ = "0.1.0"


def parallel_env(scenario="multi_obstacle", **kwargs):
    """The PettingZoo ParallelEnv ``auv_formation_v0``; see :class:`auv_env.env.AUVFormationParallelEnv`."""
    from auv_env.env.parallel import parallel_env as make

    return make(scenario=scenario, **kwargs)


def _register_gymnasium() -> None:
    import gymnasium

    if "auv_env/AUVFormation-v0" not in gymnasium.registry:
        gymnasium.register(id="auv_env/AUVFormation-v0", entry_point="auv_env.env.gym_env:AUVFormationEnv")


_register_gymnasium()

__all__ = [
    "ControllerConfig",
    "FleetState",
    "Rollout",
    "Scenario",
    "ScenarioError",
    "builtin_scenarios",
    "load_scenario",
    "parallel_env",
    "simulate",
]
