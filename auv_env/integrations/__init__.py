"""Adapters that plug the envs into other libraries' training frameworks.

Each submodule imports its library itself, so ``import auv_env`` (and this package) never needs it:

* :mod:`auv_env.integrations.benchmarl`: BenchMARL tasks over ``auv_formation_v3`` (``AUVFormationTask``).

Install recipes for every client library: ``docs/clients.md``.
"""
