"""auv-env: multi-AUV formation control and gyroscopic obstacle avoidance on SE(3).

Public surface (design section 11)::

    import auv_env
    scn = auv_env.load_scenario("multi_obstacle")           # or a path to a .toml file
    env = auv_env.parallel_env(scenario=scn, render_mode=None)   # PettingZoo ParallelEnv auv_formation_v3
    rollout = auv_env.simulate(scn, policy="reference", duration=50.0)
    gymnasium.make("auv_env/AUVFormation-v3", scenario="multi_obstacle")   # centralised Gymnasium env

``auv_env.envs.auv_formation_v3`` is the PettingZoo-style module (``env``, ``parallel_env``, ``raw_env``).
"""

import sys

from auv_env import threads as _threads

_threads.configure()  # before anything imports numba: see auv_env.threads

__version__ = "0.21.1"

# The public names are imported when first used (PEP 562), so that `import auv_env` and `auv-env --help`
# do not pay for numba and scipy (python benchmarks/bench_startup.py).
_LAZY = {
    "Rollout": "auv_env.sim",
    "simulate": "auv_env.sim",
    "builtin_scenarios": "auv_env.world.registry",
    "load_scenario": "auv_env.world.registry",
    "ControllerConfig": "auv_env.world.scenario",
    "Scenario": "auv_env.world.scenario",
    "ScenarioError": "auv_env.world.scenario",
    "FleetState": "auv_env.world.state",
}


def __getattr__(name: str):
    import importlib
    import importlib.util

    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
    elif not name.startswith("_") and importlib.util.find_spec(f"auv_env.{name}") is not None:
        value = importlib.import_module(f"auv_env.{name}")  # auv_env.sim and the like, as before
    else:
        raise AttributeError(f"module 'auv_env' has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})


def parallel_env(scenario="multi_obstacle", **kwargs):
    """The PettingZoo ParallelEnv ``auv_formation_v3``; see :class:`auv_env.env.AUVFormationParallelEnv`."""
    from auv_env.env.parallel import parallel_env as make

    return make(scenario=scenario, **kwargs)


def _register_gymnasium() -> None:
    import gymnasium

    # v0-v2 are not registered: gymnasium.make("auv_env/AUVFormation-v2") raises gymnasium's
    # DeprecatedEnv, which names v3 (v0's reward paid for ending episodes, v1's for braking to a stop,
    # v2's for turning or diving at speed)
    if "auv_env/AUVFormation-v3" not in gymnasium.registry:
        gymnasium.register(id="auv_env/AUVFormation-v3", entry_point="auv_env.env.gym_env:AUVFormationEnv")


class _AfterImport:
    """A meta-path finder that runs ``then()`` once the module ``name`` has been imported: the Gymnasium
    id is registered whether gymnasium is imported before or after auv_env, and `import auv_env` does
    not pay 0.2 s for gymnasium and numpy when nothing uses them (the CLI's --help)."""

    def __init__(self, name: str, then) -> None:
        self.name, self.then = name, then
        self._looking = False

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name or self._looking:
            return None
        import importlib.util

        self._looking = True  # the lookup below goes through the other finders, not this one
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self._looking = False
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        execute = spec.loader.exec_module

        def exec_then(module) -> None:
            execute(module)
            if self in sys.meta_path:  # done once the module has run (a find_spec alone is no import)
                sys.meta_path.remove(self)
            try:
                self.then()
            except Exception as err:  # never break the import itself
                import warnings

                warnings.warn(f"auv_env could not register its Gymnasium id: {err}", stacklevel=2)

        spec.loader.exec_module = exec_then  # this spec's loader only (a new one per lookup)
        return spec


if "gymnasium" in sys.modules:
    _register_gymnasium()
else:
    sys.meta_path.insert(0, _AfterImport("gymnasium", _register_gymnasium))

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
