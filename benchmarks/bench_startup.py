"""Start-up time of the ``auv-env`` command, in fresh processes, against the interpreter's own.

Run: ``python benchmarks/bench_startup.py [--runs 15]``. Each command runs ``--runs`` times, the
commands interleaved, and the table gives each one's median, range and ratio to a bare ``python -c
pass`` measured in the same rounds. Target (issue #33): ``auv-env --help`` under 0.3 s. The heavy
modules (numba, scipy, gymnasium) are imported by each subcommand when it runs, not by ``--help``.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass (anchor)": [sys.executable, "-c", "pass"],
    "auv-env --help": ["auv-env", "--help"],
    "auv-env simulate --help": ["auv-env", "simulate", "--help"],
    "python -c 'import auv_env'": [sys.executable, "-c", "import auv_env"],
    "auv-env scenarios": ["auv-env", "scenarios"],
}


def seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=15, help="runs of each command, interleaved")
    args = parser.parse_args(argv)
    if shutil.which("auv-env") is None:
        raise SystemExit("auv-env is not on PATH: pip install -e . first")
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for command in COMMANDS.values():  # warm the file cache and the bytecode
        seconds(command)
    for _ in range(args.runs):
        for name, command in COMMANDS.items():
            times[name].append(seconds(command))
    anchor = statistics.median(times["python -c pass (anchor)"])
    print(f"{'command':<28}  {'median s':>8}  {'range s':>13}  {'x python':>8}")
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:<28}  {median:8.3f}  {min(values):6.3f}-{max(values):.3f}  {median / anchor:8.1f}")


if __name__ == "__main__":
    main()
