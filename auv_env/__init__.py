"""auv-env: multi-AUV formation control and gyroscopic obstacle avoidance on SE(3).

Public surface (design section 11)::

    import auv_env
    scn = auv_env.load_scenario("multi_obstacle")           # or a path to a .toml file
    env = auv_env.parallel_env(scenario=scn, render_mode=None)   # PettingZoo ParallelEnv auv_formation_v1
    rollout = auv_env.simulate(scn, policy="consensus_gyro", duration=50.0)
    gymnasium.make("auv_env/AUVFormation-v1", scenario="multi_obstacle")   # centralised Gymnasium env

``auv_env.envs.auv_formation_v1`` is the PettingZoo-style module (``env``, ``parallel_env``, ``raw_env``).
"""

from auv_env import threads as _threads

_threads.configure()  # before anything imports numba: see auv_env.threads

from auv_env.sim import Rollout, simulate  # noqa: E402
from auv_env.world.registry import builtin_scenarios, load_scenario  # noqa: E402
from auv_env.world.scenario import ControllerConfig, Scenario, ScenarioError  # noqa: E402
from auv_env.world.state import FleetState  # noqa: E402

__version__ = "0.10.0"


def parallel_env(scenario="multi_obstacle", **kwargs):
    """The PettingZoo ParallelEnv ``auv_formation_v1``; see :class:`auv_env.env.AUVFormationParallelEnv`."""
    from auv_env.env.parallel import parallel_env as make

    return make(scenario=scenario, **kwargs)


def _register_gymnasium() -> None:
    import gymnasium

    # only v1 is registered: gymnasium.make("auv_env/AUVFormation-v1") then raises gymnasium's
    # DeprecatedEnv naming v1 (v0's reward paid for ending episodes)
    if "auv_env/AUVFormation-v1" not in gymnasium.registry:
        gymnasium.register(id="auv_env/AUVFormation-v1", entry_point="auv_env.env.gym_env:AUVFormationEnv")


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
