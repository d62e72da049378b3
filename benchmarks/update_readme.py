"""Re-run the benchmarks and the ablation and rewrite their tables in README.md between the markers
``<!-- BEGIN name -->`` and ``<!-- END name -->``. Run: ``python benchmarks/update_readme.py``."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

import ablation  # noqa: E402
import bench_batched  # noqa: E402
import bench_core  # noqa: E402
import bench_env  # noqa: E402
import bench_sim  # noqa: E402
import scaling  # noqa: E402

README = Path(__file__).resolve().parent.parent / "README.md"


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
        raise SystemExit(f"README.md has no <!-- BEGIN {name} --> ... <!-- END {name} --> markers")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(2), text)


def main() -> None:
    text = README.read_text()
    text = replace(text, "ablation", ablation.table())
    text = replace(text, "bench_core", as_markdown(captured(bench_core.main)))
    text = replace(text, "bench_sim", as_markdown(captured(bench_sim.main)))
    text = replace(text, "bench_env", as_markdown(captured(bench_env.main)))
    text = replace(text, "bench_batched", as_markdown(captured(bench_batched.main)))
    scaling_text = captured(
        lambda argv: scaling.main(["--plot", str(README.parent / "docs/figures/scaling.png")])
    )
    text = replace(text, "scaling", scaling_text.split("\nwrote")[0].strip())
    README.write_text(text)
    print(f"updated {README}")


if __name__ == "__main__":
    main()
