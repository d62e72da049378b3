"""The documentation site's generated pages: the scenario schema from the validator's tables, the
tutorial from its script (and the script runs, on a small budget)."""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from auv_env.world.registry import builtin_scenarios
from auv_env.world.scenario import ScenarioError, scenario_from_dict
from auv_env.world.schema import scenario_schema, schema_markdown

ROOT = Path(__file__).resolve().parent.parent


def _hook():
    spec = importlib.util.spec_from_file_location("pages_hook", ROOT / "docs" / "_hooks" / "pages.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_every_key_the_validator_takes_has_words_on_the_schema_page():
    tables = scenario_schema()
    assert len(tables) >= 10
    for table in tables:
        for key in table.keys:
            assert key.expected, f"{table.name}.{key.name} has no words on the schema page"


def test_the_schema_lists_exactly_the_keys_the_validator_takes():
    """A key the schema page lists is taken; a key it does not is refused by name."""
    top = next(t for t in scenario_schema() if t.name == "top level")
    assert {k.name for k in top.keys} >= {"duration", "vehicle", "formation", "auv", "obstacle", "event"}
    obstacle = next(t for t in scenario_schema() if t.name == "[[obstacle]]")
    raw = {
        "duration": 5.0,
        "formation": {"topology": "complete", "slots": [{"position": [0, 0, 0]}, {"position": [0, 5, 0]}]},
        "auv": [{"position": [0, 0, 0]}, {"position": [0, 5, 0]}],
        "obstacle": [{k.name: v for k, v in zip(obstacle.keys, ([20, 0, 0], 1.0, [0, 0, 0]), strict=True)}],
    }
    scenario_from_dict(raw)
    raw["obstacle"][0]["colour"] = "red"
    with pytest.raises(ScenarioError, match="colour"):
        scenario_from_dict(raw)


def test_the_scenario_page_lists_every_shipped_scenario():
    page = _hook()._scenarios_page()
    for name in builtin_scenarios():
        assert f"| `{name}` |" in page
    assert schema_markdown() in page


def test_the_tutorial_page_is_its_script():
    script = (ROOT / "examples" / "tutorial.py").read_text()
    page = _hook().percent_script_markdown(script)
    assert page.startswith("# Tutorial")
    assert "```python\nimport os" in page and "# %%" not in page
    for figure in ("tutorial/reference/trajectories.png", "tutorial/evaluation/evaluation.png"):
        assert figure in page and (ROOT / "docs" / figure).is_file(), figure


@pytest.mark.slow
def test_the_tutorial_runs_on_a_small_budget(tmp_path):
    env = {
        **os.environ, "AUV_ENV_TUTORIAL_TIMESTEPS": "2048", "AUV_ENV_TUTORIAL_SEEDS": "2",
        "AUV_ENV_TUTORIAL_OUT": str(tmp_path),
    }  # fmt: skip
    done = subprocess.run(
        [sys.executable, "examples/tutorial.py"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=1800,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    for figure in ("reference/trajectories.png", "evaluation/evaluation.png", "residual/trajectories.png"):
        assert (tmp_path / figure).stat().st_size > 10_000, figure
    assert "the tutorial took" in done.stdout
