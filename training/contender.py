"""What a contender is, and how one is named: the protocol every policy of an evaluation follows and
the spec strings that build one (:func:`training.contenders.make_contender`).

This module imports only numpy, so the simulator and the command line can parse a spec at start-up
without the learned policies' dependencies (torch, stable-baselines3), which
:mod:`training.contenders` loads only for a model.

A **spec** is one of:

* ``reference`` (old name ``consensus_gyro``): the paper's controller on the perceived state;
* ``predictor``: the reference with each neighbour's last received state propagated to now along its
  own twist, ``g exp(age xi)`` (the same as ``reference`` without a ``[communication]`` channel);
* ``filtered``: the reference on the Kalman filter's estimate (:mod:`baselines.state_filter`);
* ``zero`` (old name ``none``): no action, the fleet drifts;
* ``apf``: the artificial-potential-field baseline (:mod:`baselines.potential_field`);
* ``residual:PATH[.zip]``: a base policy plus a trained residual (``auv-env train``, mode residual);
* ``ppo:PATH[.zip]``: plain PPO (``auv-env train``, mode plain);
* ``shielded:SPEC``: any of those with the safety shield (:mod:`baselines.shield`) on its wrench.

A **contender** acts on a batch of ``E`` episodes of ``N`` AUVs:
``act(seen, memory) -> (action (E, N, 6), memory)``, with ``memory`` from ``initial_memory(E)``; it
never keeps state of its own, so one contender serves any number of episodes. Its ``units`` say what
its action is, and each keeps its native units (converting would change the committed numbers by
rounding):

* ``"wrench"``: a body wrench ``(tau, u)`` in N m and N, before the vehicle's limits (the scripted
  policies: ``reference``, ``predictor``, ``filtered``, ``zero``, ``apf``);
* ``"normalised"``: the env's action in ``[-1, 1]^6``, which the env multiplies by its
  ``action_scale`` (the learned policies: ``residual:PATH``, ``ppo:PATH``).

:func:`env_action` turns either into the env's normalised action, exactly as the env's step expects.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from auv_env.world.state import Seen

__all__ = [
    "ALIASES",
    "KINDS",
    "SHIELDED",
    "SPEC_FORMS",
    "UNITS",
    "Contender",
    "ContenderSpec",
    "Seen",
    "SpecError",
    "absolute_spec",
    "env_action",
    "parse_spec",
]

#: What a contender's action is: a body wrench (N m, N) or the env's normalised action in [-1, 1].
UNITS = ("wrench", "normalised")
#: The kinds of contender: the scripted ones need no file, the learned ones name a model.
SCRIPTED = ("reference", "predictor", "filtered", "zero", "apf")
LEARNED = ("residual", "ppo")
KINDS = (*SCRIPTED, *LEARNED)
#: Old names still accepted (as ``auv_env.sim.ALIASES``): the simulator's names before 0.3 and 0.11.
ALIASES = {"consensus_gyro": "reference", "none": "zero"}
#: The valid forms of a spec, as an error names them.
SPEC_FORMS = (
    "reference (or consensus_gyro), filtered, zero (or none), apf, residual:PATH or ppo:PATH, each also as "
    "shielded:SPEC"
)
#: The prefix that puts the safety shield on a spec.
SHIELDED = "shielded:"


class SpecError(ValueError):
    """A spec string that names no contender; the message lists the valid forms."""


@runtime_checkable
class Contender(Protocol):
    """A policy of an evaluation (see the module docstring)."""

    #: the name its rows carry in a table
    name: str
    #: ``"wrench"`` or ``"normalised"`` (:data:`UNITS`)
    units: str

    def initial_memory(self, episodes: int) -> Any:
        """The memory of ``episodes`` episodes at their start."""

    def act(self, seen: Seen, memory: Any) -> tuple[np.ndarray, Any]:
        """``(action (E, N, 6), next memory)`` in :attr:`units`."""


@dataclass(frozen=True)
class ContenderSpec:
    """A parsed spec: ``kind`` in :data:`KINDS`, ``path`` the model of a learned one (else ``None``),
    ``shielded`` whether the safety shield filters its wrench."""

    kind: str
    path: Path | None = None
    shielded: bool = False

    def __str__(self) -> str:
        bare = self.kind if self.path is None else f"{self.kind}:{self.path}"
        return SHIELDED + bare if self.shielded else bare


def parse_spec(spec: str) -> ContenderSpec:
    """The :class:`ContenderSpec` of a spec string; :class:`SpecError` naming the valid forms for
    anything else. The model file is not looked for here (:func:`training.contenders.load_contender`
    does, with the error that fits)."""
    if not isinstance(spec, str):
        raise SpecError(f"a contender spec is a string ({SPEC_FORMS}), got {spec!r}")
    if spec.startswith(SHIELDED):
        inner = spec.removeprefix(SHIELDED)
        if inner.startswith(SHIELDED):
            raise SpecError(f"{spec!r}: one shield is enough (shielded:SPEC, once)")
        if not inner:
            raise SpecError(f"{spec!r}: shielded: takes a spec, e.g. shielded:reference")
        parsed = parse_spec(inner)
        return ContenderSpec(parsed.kind, parsed.path, shielded=True)
    spec = ALIASES.get(spec, spec)
    if spec in SCRIPTED:
        return ContenderSpec(spec)
    kind, sep, path = spec.partition(":")
    if kind in SCRIPTED and sep:
        raise SpecError(f"{kind} takes no model: give {kind!r} alone, not {spec!r}")
    if kind not in LEARNED or not sep or not path:
        raise SpecError(f"unknown policy {spec!r}; expected {SPEC_FORMS}")
    return ContenderSpec(kind, Path(path))


def absolute_spec(spec: str) -> str:
    """``residual:PATH`` and ``ppo:PATH`` with the path made absolute (a Ray worker does not share the
    driver's working directory), shielded or not; other specs as they are."""
    if spec.startswith(SHIELDED):
        return SHIELDED + absolute_spec(spec.removeprefix(SHIELDED))
    kind, sep, path = spec.partition(":")
    if not sep or kind not in LEARNED:
        return spec
    return f"{kind}:{Path(path).resolve()}"


def env_action(action: np.ndarray, units: str, action_scale: np.ndarray) -> np.ndarray:
    """The env's normalised action ``(..., 6)`` for a contender's ``action`` in ``units``: a wrench is
    divided by the env's ``action_scale`` and clipped to ``[-1, 1]`` (the env saturates at its scale);
    a normalised action is clipped."""
    if units == "wrench":
        action = np.asarray(action, dtype=np.float64) / action_scale
    elif units == "normalised":
        action = np.array(action, dtype=np.float64)
    else:
        raise ValueError(f"units must be one of {UNITS}, got {units!r}")
    np.maximum(action, -1.0, out=action)
    return np.minimum(action, 1.0, out=action)
