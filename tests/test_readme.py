"""The README's Python examples run as written (docs that match the code)."""

import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"```python\n(.*?)```", README.read_text(), re.S)


def test_the_readme_has_python_examples():
    assert len(BLOCKS) >= 3


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_a_readme_example_runs(index):
    exec(compile(BLOCKS[index], f"README.md python block {index}", "exec"), {})


def test_the_readme_shows_the_study_as_written():
    """The study's overview and targets in the README are the files `auv-env study` wrote."""
    study = README.parent / "docs" / "study"
    text = README.read_text()
    for name in ("overview.md", "targets.md", "ablation.md"):
        assert (study / name).read_text().strip() in text, f"README's copy of docs/study/{name} is stale"
