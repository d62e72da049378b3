"""PettingZoo-style environment modules: ``from auv_env.envs import auv_formation_v3``.

``auv_formation_v3`` is the current version. A removed one (``auv_formation_v0`` to ``auv_formation_v2``)
resolves through PettingZoo's own deprecation handler, whose ``env()``, ``parallel_env()`` and
``raw_env()`` raise ``DeprecatedEnv`` naming v3.
"""

from pettingzoo.utils.deprecated_module import deprecated_handler


def __getattr__(env_name):
    return deprecated_handler(env_name, __path__, __name__)
