"""The README's and the documentation pages' Python examples run as written, their commands are ones
the CLI takes, and their copies of generated tables are the files (docs that match the code)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
#: The README and the site's pages (docs/*.md: the study's own tables below them are written by commands)
PAGES = [README, *sorted((ROOT / "docs").glob("*.md"))]
TEXT = {page: page.read_text() for page in PAGES}
BLOCKS = [
    (page, k, block)
    for page in PAGES
    for k, block in enumerate(re.findall(r"```python\n(.*?)```", TEXT[page], re.S))
]


def test_the_pages_have_python_examples():
    assert len(BLOCKS) >= 3
    assert re.findall(r"```python\n(.*?)```", TEXT[README], re.S), "the README's quick start"


@pytest.mark.parametrize(
    "index", range(len(BLOCKS)), ids=[f"{p.relative_to(ROOT)}-{k}" for p, k, _ in BLOCKS]
)
def test_a_page_example_runs(index):
    page, k, block = BLOCKS[index]
    try:
        exec(compile(block, f"{page.relative_to(ROOT)} python block {k}", "exec"), {})
    except ModuleNotFoundError as err:  # a client's own venv (docs/clients.md): .ci/run tests it there
        if err.name.split(".")[0] in ("auv_env", "baselines", "training"):
            raise
        pytest.skip(f"needs {err.name}, which this venv does not have")


def test_the_study_page_shows_the_study_as_written():
    """The study's overview and targets on its page are the files `auv-env study` wrote."""
    study = ROOT / "docs" / "study"
    text = (ROOT / "docs" / "residual-rl.md").read_text()
    for name in ("overview.md", "targets.md", "ablation.md"):
        assert (study / name).read_text().strip() in text, f"docs/residual-rl.md's docs/study/{name} is stale"


def test_the_fleets_page_shows_the_fleet_study_as_written():
    """The fleet study's table and targets on docs/fleets.md are the files `auv-env study fleets` wrote."""
    text = (ROOT / "docs" / "fleets.md").read_text()
    for name in ("table.md", "targets.md"):
        written = (ROOT / "docs" / "fleets" / "study" / name).read_text().strip()
        assert written in text, f"docs/fleets.md's docs/fleets/study/{name} is stale"


def _commands() -> list[list[str]]:
    """Every ``auv-env ...`` command of the pages' shell blocks, continuation lines joined."""
    import shlex

    commands = []
    for block in re.findall(r"```bash\n(.*?)```", "\n".join(TEXT.values()), re.S):
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part.split(">")[0], comments=True)  # no redirection
                if words[:1] == ["auv-env"] and "--help" not in words:
                    commands.append(words[1:])
    return commands


def test_the_pages_have_commands():
    assert len(_commands()) >= 20


@pytest.mark.parametrize("argv", _commands(), ids=" ".join)
def test_a_readme_command_is_one_the_cli_takes(argv):
    from auv_env.cli import build_parser

    args = build_parser().parse_args(argv)  # argparse exits on an unknown command, flag or choice
    assert args.func is not None


def test_ci_runs_the_documented_commands_verbatim():
    """`.ci/run` runs the README's test command, the RLlib page's and the client recipes of
    docs/clients.md as written (after their venv lines), so a recipe that stops resolving fails CI."""
    ci = (ROOT / ".ci" / "run").read_text()
    for venv, page in ((".venv", README), (".venv-rllib", ROOT / "docs" / "ray.md")):
        line = next(
            x
            for x in TEXT[page].splitlines()
            if x.startswith(f"python3 -m venv {venv} && ") and "pytest" in x
        )
        command = line.split("/bin/activate && ", 1)[1]
        assert command in ci, f".ci/run does not run {page.name}'s {venv} command: {command}"
    clients = (README.parent / "docs" / "clients.md").read_text()
    recipes = re.findall(r"`(pip install torch==2\.13\.0 && pip install -c constraints/[^`]+)`", clients)
    for name in ("benchmarl", "agilerl", "sb3.txt -c constraints/torchrl"):
        recipe = next(r for r in recipes if f"constraints/{name}" in r)
        assert recipe in ci, f".ci/run does not run docs/clients.md's recipe: {recipe}"
