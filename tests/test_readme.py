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


def _commands() -> list[list[str]]:
    """Every ``auv-env ...`` command of the README's shell blocks, continuation lines joined."""
    import shlex

    commands = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part.split(">")[0], comments=True)  # no redirection
                if words[:1] == ["auv-env"] and "--help" not in words:
                    commands.append(words[1:])
    return commands


def test_the_readme_has_commands():
    assert len(_commands()) >= 20


@pytest.mark.parametrize("argv", _commands(), ids=" ".join)
def test_a_readme_command_is_one_the_cli_takes(argv):
    from auv_env.cli import build_parser

    args = build_parser().parse_args(argv)  # argparse exits on an unknown command, flag or choice
    assert args.func is not None


def test_ci_runs_the_documented_commands_verbatim():
    """`.ci/run` runs the README's test and RLlib commands and the client recipes of docs/clients.md as
    written (after their venv lines), so a recipe that stops resolving fails CI."""
    ci = (README.parent / ".ci" / "run").read_text()
    readme = README.read_text()
    for venv in (".venv", ".venv-rllib"):
        line = next(
            x for x in readme.splitlines() if x.startswith(f"python3 -m venv {venv} && ") and "pytest" in x
        )
        command = line.split("/bin/activate && ", 1)[1]
        assert command in ci, f".ci/run does not run the README's {venv} command: {command}"
    clients = (README.parent / "docs" / "clients.md").read_text()
    recipes = re.findall(r"`(pip install torch==2\.13\.0 && pip install -c constraints/[^`]+)`", clients)
    for name in ("benchmarl", "agilerl", "sb3.txt -c constraints/torchrl"):
        recipe = next(r for r in recipes if f"constraints/{name}" in r)
        assert recipe in ci, f".ci/run does not run docs/clients.md's recipe: {recipe}"
