"""Re-run the benchmarks, the ablation and the reward ranking and rewrite their tables in the pages
(README.md, docs/*.md) between the markers ``<!-- BEGIN name -->`` and ``<!-- END name -->``.

Run: ``python benchmarks/update_readme.py [SECTION ...]`` (all sections by default; the env and batch
benchmarks need ``pip install -e ".[bench]"``)."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import ablation  # noqa: E402
import bench_batched  # noqa: E402
import bench_compile  # noqa: E402
import bench_core  # noqa: E402
import bench_env  # noqa: E402
import bench_sim  # noqa: E402
import bench_startup  # noqa: E402
import bench_threads  # noqa: E402
import reward_ranking  # noqa: E402
import scaling  # noqa: E402

README = Path(__file__).resolve().parent.parent / "README.md"
#: The pages whose <!-- BEGIN name --> ... <!-- END name --> markers hold the tables (the site's pages)
PAGES = [README, *sorted((README.parent / "docs").glob("*.md"))]


def as_markdown(text: str) -> str:
    """A benchmark's fixed-width table as a Markdown table (columns split on two or more spaces)."""
    rows = [re.split(r"\s{2,}", line.strip()) for line in text.strip().splitlines()]
    width = len(rows[0])
    rows = [r + [""] * (width - len(r)) for r in rows]
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * width]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def captured(fn) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        fn([])
    return buf.getvalue()


def replace(text: str, name: str, body: str) -> str:
    pattern = re.compile(rf"(<!-- BEGIN {name} -->\n).*?(<!-- END {name} -->)", re.S)
    if not pattern.search(text):
        raise SystemExit(f"no page has <!-- BEGIN {name} --> ... <!-- END {name} --> markers")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(2), text)


def _scaling() -> str:
    out = captured(lambda argv: scaling.main(["--plot", str(README.parent / "docs/figures/scaling.png")]))
    return out.split("\nwrote")[0].strip()


def _batched() -> str:
    """Both thread settings: one thread on one core each (in a fresh process, since pinning cannot be
    undone), then the default threads."""
    import subprocess

    one = subprocess.run(
        [sys.executable, str(Path(__file__).with_name("bench_batched.py")), "--threads", "1"],
        capture_output=True,
        text=True,
        check=True,
    )
    settings = [line for line in one.stderr.splitlines() if line.startswith(("threads:", "cores:"))]
    default = captured(bench_batched.main)
    return as_markdown(one.stdout) + "\n\n" + "; ".join(settings) + "\n\n" + as_markdown(default)


def _threads() -> str:
    table, _, seen = captured(bench_threads.main).partition("\nthread settings seen by the workers:")
    lines = [f"- {line.strip()}" for line in seen.strip().splitlines()]
    return as_markdown(table) + "\n\nThread settings the workers reported:\n\n" + "\n".join(lines)


SECTIONS = {
    "ablation": ablation.table,
    "reward_ranking": reward_ranking.table,
    "bench_core": lambda: as_markdown(captured(bench_core.main)),
    "bench_sim": lambda: as_markdown(captured(bench_sim.main)),
    "bench_env": lambda: as_markdown(captured(bench_env.main)),
    "bench_batched": _batched,
    "scaling": _scaling,
    "bench_threads": _threads,
    "bench_compile": lambda: captured(lambda argv: bench_compile.main()),
    "bench_startup": lambda: as_markdown(captured(bench_startup.main)),
}
# bench_clients is run by hand with each client's venv (docs/performance.md, "Threads"): its table is pasted


def main(argv=None) -> None:
    names = (sys.argv[1:] if argv is None else argv) or list(SECTIONS)
    unknown = sorted(set(names) - set(SECTIONS))
    if unknown:
        raise SystemExit(f"unknown section(s) {unknown}; sections: {list(SECTIONS)}")
    texts = {page: page.read_text() for page in PAGES}
    for name in names:
        page = next((p for p, t in texts.items() if f"<!-- BEGIN {name} -->" in t), None)
        if page is None:
            raise SystemExit(f"no page has <!-- BEGIN {name} --> ... <!-- END {name} --> markers")
        print(f"running {name} ({page.name}) ...", flush=True)
        texts[page] = replace(texts[page], name, SECTIONS[name]())
        page.write_text(texts[page])
    print(f"updated: {', '.join(names)}")


if __name__ == "__main__":
    main()
