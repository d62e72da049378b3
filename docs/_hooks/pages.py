"""MkDocs hook: the pages made from the code at build time, so that they cannot drift from it.

* ``scenarios.md``: the shipped scenarios (the registry's own list) and the TOML schema
  (:func:`auv_env.world.schema.schema_markdown`, read off the validator's tables).
* ``changelog.md``: the repository's ``CHANGELOG.md``.
* The API reference's docstrings use Sphinx's roles (``:class:`~a.b.C```), which mkdocstrings leaves
  as text: ``on_page_content`` shows them as the code they name (``C``), as Sphinx would.
* ``tutorial.md``: ``examples/tutorial.py`` (a percent-format script, which CI runs), its Markdown
  cells as text and its code cells as code.
"""

from __future__ import annotations

import html
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _scenarios_page() -> str:
    from auv_env.world.registry import builtin_scenarios
    from auv_env.world.schema import schema_markdown

    rows = "\n".join(f"| `{name}` | {text} |" for name, text in sorted(builtin_scenarios().items()))
    return f"""# Scenarios and their schema

A scenario is a TOML file (the shipped ones are in `auv_env/scenarios/`) or a generated family drawn
from a seed. `auv-env scenarios` lists them; any name below works wherever a scenario is taken
(`auv-env simulate NAME`, `auv_env.parallel_env(NAME)`, `gymnasium.make(..., scenario=NAME)`,
`BatchedFleet(NAME)`), and so does a path to a file of your own.

| scenario | what it is |
|---|---|
{rows}

Every table and key a file may hold follows, generated from the validator's own tables when this
site was built: a key not listed is an error that names it, and every value is checked as stated.
Times are in seconds, lengths in metres, twists in the order `(Omega, v)` (design document, section 1).

{schema_markdown()}"""


def percent_script_markdown(source: str) -> str:
    """A percent-format script (``# %%`` cells; ``# %% [markdown]`` ones commented Markdown) as
    Markdown: what jupytext would show, without needing it to build the site."""
    parts = []
    for cell in source.split("# %%")[1:]:
        header, _, body = cell.partition("\n")
        if header.strip() == "[markdown]":
            lines = [line[2:] if line.startswith("# ") else line.lstrip("#") for line in body.splitlines()]
            parts.append("\n".join(lines).strip())
        elif body.strip():
            parts.append(f"```python\n{body.strip()}\n```")
    return "\n\n".join(parts) + "\n"


def on_files(files, config):
    from mkdocs.structure.files import File  # here: the tests import this module without mkdocs

    tutorial = (ROOT / "examples" / "tutorial.py").read_text()
    files.append(File.generated(config, "tutorial.md", content=percent_script_markdown(tutorial)))
    files.append(File.generated(config, "scenarios.md", content=_scenarios_page()))
    changelog = (ROOT / "CHANGELOG.md").read_text()
    files.append(File.generated(config, "changelog.md", content=changelog))
    return files


_ROLE = re.compile(r":(?:class|meth|func|attr|data|mod|obj|exc):<code>([^<]*)</code>")


def _named(match: re.Match) -> str:
    """What Sphinx shows for a role's target: ``title <target>`` its title, ``~a.b.C`` just ``C``."""
    text = html.unescape(match.group(1))
    titled = re.fullmatch(r"(.*?)\s*<(.+)>", text)
    if titled:
        text = titled.group(1)
    elif text.startswith("~"):
        text = text[1:].rsplit(".", 1)[-1]
    return f"<code>{html.escape(text)}</code>"


def on_page_content(content, page, config, files):
    return _ROLE.sub(_named, content)
