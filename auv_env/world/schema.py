"""The scenario file's schema, read off the validator's own tables (so a page made from it cannot drift).

:func:`scenario_schema` lists every table of a scenario TOML file with its keys, and for each key what
the validator expects and its default where the validator has one; :func:`schema_markdown` renders it
(the documentation site's scenario page is generated from it at build time).
"""

from __future__ import annotations

import dataclasses
import re
from typing import NamedTuple

from auv_env.dynamics.params import VehicleParams
from auv_env.world import acoustic, disturbance, events, scenario, sonar

__all__ = ["DESCRIPTIONS", "SchemaKey", "SchemaTable", "scenario_schema", "schema_markdown"]


class SchemaKey(NamedTuple):
    name: str
    expected: str  # what the validator accepts, in its own words ("" where it checks elsewhere)
    default: str  # "" where the key has no default (required, or absent means none)


class SchemaTable(NamedTuple):
    name: str  # as written in a file: "[controller]", "[[auv]]"
    summary: str
    keys: tuple[SchemaKey, ...]


#: Words for the keys the validator checks in code rather than by a table of checks (a key the
#: validator takes without words here fails tests/test_docs.py).
DESCRIPTIONS = {
    "name": "the scenario's name (a string)",
    "title": "a title in words, for figures (a string)",
    "description": "one line for `auv-env scenarios` (a string)",
    "duration": "episode length (s), > 0",
    "control_dt": "control period (s), > 0; a whole number of physics steps",
    "physics_dt": "RKMK4 step (s), > 0, at most control_dt; checked against the vehicle's stiffness",
    "vehicle": "at the top: the [vehicle] table; in an [[auv]]: a [vehicles.NAME] name or a shipped vehicle",
    "vehicles": "tables [vehicles.NAME], each of [vehicle]'s schema",
    "controller": "the [controller] table",
    "formation": "the [formation] table",
    "auv": "the [[auv]] tables, one per AUV",
    "obstacle": "the [[obstacle]] tables",
    "disturbance": "the [disturbance] table",
    "communication": "the [communication] table (an acoustic channel)",
    "sonar": "the [sonar] table",
    "event": "the [[event]] tables (scheduled failures)",
    "topology": "complete, ring, line or star",
    "adjacency": "an N x N symmetric 0/1 (or weighted) matrix instead of a named topology",
    "slots": "the [[formation.slots]] tables, one per AUV",
    "position": "3 numbers (m, inertial)",
    "rotvec": "3 numbers, a rotation vector (rad)",
    "twist": "6 numbers, the body twist (Omega, v) (rad/s, m/s)",
    "center": "3 numbers (m, inertial)",
    "radius": "a number > 0 (m)",
    "velocity": "3 numbers (m/s, inertial), constant",
    "current": "3 numbers (m/s, inertial), the mean water velocity",
    "t": "the time (s) in [0, duration]",
    "kind": "lost or thrust_loss",
    "axis": "for a thrust_loss: roll, pitch, yaw, surge, sway or heave",
}


def _checked(keys, checks, words=None) -> tuple[SchemaKey, ...]:
    words = {**DESCRIPTIONS, **(words or {})}
    return tuple(SchemaKey(k, checks[k].expected if k in checks else words.get(k, ""), "") for k in keys)


def _dataclass_keys(cls, keys=None) -> tuple[SchemaKey, ...]:
    """A dataclass's fields (those of ``keys``, all by default) as keys: their defaults and the class
    docstring's ``Attributes:`` words for each."""
    doc = cls.__doc__ or ""
    described = dict(re.findall(r"^\s{8}(\w+): (.+?)(?=\n\s{8}\w+: |\n\s*\n|\Z)", doc, re.S | re.M))
    out = []
    for f in dataclasses.fields(cls):
        if f.name.startswith("_") or (keys is not None and f.name not in keys):
            continue
        default = "" if f.default is dataclasses.MISSING else repr(f.default)
        words = described.get(f.name, "")
        out.append(SchemaKey(f.name, " ".join(words.replace("``", "`").split()), default))
    return tuple(out)


def scenario_schema() -> tuple[SchemaTable, ...]:
    """Every table of a scenario file, in the validator's order, with the keys it accepts."""
    return (
        SchemaTable("top level", "the scenario's name, times and tables", _checked(scenario._TOP_KEYS, {})),
        SchemaTable(
            "[vehicle], [vehicles.NAME]",
            "a vehicle's rigid body, damping and limits (NAME: any, or a shipped vehicle's: `paper`, "
            "`bluerov2_heavy`); a key left out takes the paper's vehicle's value",
            _dataclass_keys(VehicleParams, scenario._VEHICLE_KEYS),
        ),
        SchemaTable("[controller]", "the paper's controller", _dataclass_keys(scenario.ControllerConfig)),
        SchemaTable(
            "[formation]", "the desired formation and topology", _checked(scenario._FORMATION_KEYS, {})
        ),
        SchemaTable("[[formation.slots]]", "one slot per AUV", _checked(scenario._SLOT_KEYS, {})),
        SchemaTable("[[auv]]", "one AUV's initial state and vehicle", _checked(scenario._AUV_KEYS, {})),
        SchemaTable(
            "[[obstacle]]", "a sphere (moving at a constant velocity)", _checked(scenario._OBSTACLE_KEYS, {})
        ),
        SchemaTable(
            "[disturbance]",
            "currents, sensing noise and model error",
            _checked(disturbance.Disturbance.KEYS, disturbance.CHECKS),
        ),
        SchemaTable(
            "[communication]",
            "an acoustic modem (TDMA, lossy)",
            _checked(tuple(acoustic.CHECKS), acoustic.CHECKS),
        ),
        SchemaTable(
            "[sonar]", "an onboard forward-looking sonar", _checked(tuple(sonar.CHECKS), sonar.CHECKS)
        ),
        SchemaTable(
            "[[event]]",
            "a scheduled failure",
            _checked(events._KEYS, {}, {"auv": "the AUV's index, 0 to N - 1"}),
        ),
    )


def schema_markdown() -> str:
    """:func:`scenario_schema` as Markdown: one table per scenario table."""
    parts = []
    for table in scenario_schema():
        parts.append(f"## `{table.name}`\n\n{table.summary[0].upper()}{table.summary[1:]}.\n")
        parts.append("| key | expected | default |\n|---|---|---|")
        for key in table.keys:
            expected = key.expected.replace("|", "\\|")
            parts.append(f"| `{key.name}` | {expected} | {f'`{key.default}`' if key.default else ''} |")
        parts.append("")
    return "\n".join(parts)
