"""auv-env: multi-AUV formation control and gyroscopic obstacle avoidance on SE(3).

Public surface (SPEC section 11)::

    import auv_env
    scn = auv_env.load_scenario("multi_obstacle")           # or a path to a .toml file
    rollout = auv_env.simulate(scn, policy="consensus_gyro", duration=50.0)
"""

from auv_env.sim import Rollout, simulate
from auv_env.world.scenario import ControllerConfig, Scenario, ScenarioError, builtin_scenarios, load_scenario
from auv_env.world.state import FleetState

__version__ = "0.1.0"

__all__ = [
    "ControllerConfig",
    "FleetState",
    "Rollout",
    "Scenario",
    "ScenarioError",
    "builtin_scenarios",
    "load_scenario",
    "simulate",
]
