"""Fault injection: kill -9, a full disk, read-only outputs, corrupt models and TOML. Is anything lost?

    python -m benchmarks.fault_injection [--quick] [--seed 0] [--show obscure,silent,lost]

Every trial runs the command line (``python -m auv_env.cli``) in a fresh process, as a user would, and
is classed:

* ``typed``: the right outcome. A fault that should be survived was (a killed run resumes to a complete
  model and its stale temporaries are gone; a killed or failed write leaves the previous set whole, or
  a set that the next run refuses); a bad input or a fault that cannot be survived ends in one line,
  ``auv-env CMD: error: ...``, naming the file or key, with no traceback.
* ``obscure``: an error, but not one line naming the file (a traceback, another library's message).
* ``silent``: exit 0 where the input was bad, or an output set that mixes two runs.
* ``lost``: a file that was complete before the fault (a checkpoint, the previous output set) is gone
  or unreadable, or a run with a complete checkpoint cannot be resumed.

Kills land at random instants of a training run, and inside each kind of save (the process kills
itself when it is about to fsync the temporary of a checkpoint's model or state, the final model, its
summary, a simulate output, or rename a staged output into place). A full disk is a small tmpfs when
this process may mount one (root), else a file-size limit in the child (``RLIMIT_FSIZE``: writes past
it fail with EFBIG, "File too large", rather than ENOSPC). Read-only outputs are a tmpfs remounted
read-only (a chmod does not stop root), else a chmod. ``--quick`` draws fewer random instants and
offsets (a few minutes on two cores).
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
import zipfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("typed", "obscure", "silent", "lost")
ROLLOUT = 16 * 2 * 3  # n_steps x episodes x AUVs
TRAIN = ["scenario=formation_disturbed", "n_episodes=2", f"checkpoint_every={ROLLOUT}", "ppo.n_steps=16",
         "ppo.batch_size=48", "ppo.n_epochs=1", "name=r.1"]  # fmt: skip
SIM = ["--quiet", "--duration", "4"]


@dataclass
class Trial:
    fault: str
    label: str
    outcome: str
    detail: str = ""


def cli(argv: list[str], cwd: Path, pre: str = "", timeout: float = 600) -> tuple[int, str]:
    """``auv-env *argv`` in a fresh process after ``pre`` (Python run first); (exit status, stderr)."""
    code = textwrap.dedent(pre) + f"\nimport sys\nfrom auv_env.cli import main\nsys.exit(main({argv!r}))\n"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "AUV_ENV_COMPILE_HELPER": "0"}
    p = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                       timeout=timeout)  # fmt: skip
    return p.returncode, p.stderr


def start(argv: list[str], cwd: Path, pre: str = "") -> subprocess.Popen:
    code = textwrap.dedent(pre) + f"\nimport sys\nfrom auv_env.cli import main\nsys.exit(main({argv!r}))\n"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "AUV_ENV_COMPILE_HELPER": "0"}
    return subprocess.Popen([sys.executable, "-c", code], cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip


def error_class(code: int, err: str, *names) -> tuple[str, str]:
    """``typed`` for a one-line error naming one of ``names``; ``obscure`` for another error;
    ``silent`` for exit 0."""
    lines = [line for line in err.splitlines() if line.strip()]
    if code == 0:
        return "silent", "exit 0"
    one = len(lines) == 1 and ": error: " in lines[0] and "Traceback" not in err
    if one and (not names or any(str(n) in lines[0] for n in names)):
        return "typed", lines[0][:160]
    return "obscure", (lines[-1] if lines else f"exit {code}, no message")[:160]


def kill_at(call: str, pattern: str, nth: int = 1) -> str:
    """Python that SIGKILLs this process at the ``nth`` ``os.fsync`` of a file, or ``os.replace`` onto a
    path, whose name contains ``pattern``: in the middle of a save."""
    return f"""
        import os, signal
        _real, _seen = os.{call}, [0]
        def _hook(*args, **kwargs):
            target = os.readlink(f"/proc/self/fd/{{args[0]}}") if {call!r} == "fsync" else str(args[1])
            if {pattern!r} in target:
                _seen[0] += 1
                if _seen[0] == {nth}:
                    os.kill(os.getpid(), signal.SIGKILL)
            return _real(*args, **kwargs)
        os.{call} = _hook
    """


def train_argv(out: Path, *more: str, total: int = 4) -> list[str]:
    sets = [*TRAIN, f"out={out}", f"total_timesteps={total * ROLLOUT}", *more]
    return ["train", "--quiet", *(f"--set={s}" for s in sets)]


def stale_temporaries(out: Path) -> list[Path]:
    return [p for p in out.rglob(".*.tmp")]


def check_resumable(out: Path, total: int) -> tuple[str, str]:
    """After a killed training run in ``out``: resume it, and class what happened."""
    from training.model_file import ModelFileError, check_model_file
    from training.run_files import RunFiles

    files = RunFiles(out, "r.1")
    latest = files.latest_checkpoint()
    if files.model.is_file() and latest is None:
        try:
            check_model_file(files.model)
        except ModelFileError as err:
            return "lost", f"the finished model is unreadable: {err}"
        return "typed", "finished before the kill"
    code, err = cli(["train", "--quiet", "--resume", str(files.target)], out.parent)
    if latest is None:
        outcome = error_class(code, err, "no complete checkpoint")
        return outcome[0], "killed before its first checkpoint: " + outcome[1]
    if code != 0:
        return "lost", f"a complete checkpoint ({latest[0].name}) but resume failed: {err.strip()[-160:]}"
    meta = check_model_file(files.model)
    if not (meta["complete"] and meta["timesteps"] == total * ROLLOUT):
        return "lost", f"resumed to an incomplete model: {meta['timesteps']} timesteps"
    stale = [p for p in stale_temporaries(out) if "tensorboard" not in p.parts]
    if stale:
        return "silent", f"stale temporaries left: {[p.name for p in stale]}"
    return "typed", f"resumed from {latest[0].name}"


# ---- training: kill -9 -----------------------------------------------------------------------------


def training_kills(work: Path, rng: random.Random, n: int) -> list[Trial]:
    trials = []
    for k in range(n):
        out = work / f"kill{k}"
        delay = rng.uniform(4.0, 14.0)
        proc = start(train_argv(out, total=6), work)
        time.sleep(delay)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        outcome, detail = check_resumable(out, 6)
        trials.append(Trial("kill -9, training (random instant)", f"after {delay:.1f} s", outcome, detail))
    saves = [
        ("a checkpoint's model", "fsync", "_steps.zip", 2),
        ("a checkpoint's state", "fsync", ".state.pkl", 2),
        ("the final model", "fsync", "/.r.1.zip.", 1),
        ("the final summary", "fsync", "/.r.1.toml.", 1),
    ]
    for label, call, pattern, nth in saves:
        out = work / f"save-{pattern.strip('/_.')}"
        code, _ = cli(train_argv(out), work, pre=kill_at(call, pattern, nth))
        if code != -signal.SIGKILL:
            trials.append(
                Trial("kill -9, training (in a save)", label, "obscure", f"not killed: exit {code}")
            )
            continue
        outcome, detail = check_resumable(out, 4)
        trials.append(Trial("kill -9, training (in a save)", label, outcome, detail))
    return trials


# ---- simulate: kill -9 in its saves -------------------------------------------------------------------


def set_state(out: Path) -> tuple[str, str]:
    """``("whole", scenario)`` when ``out``'s metrics.json vouches for a consistent set, ``("none", "")``
    when it has none, ``("mixed", why)`` when it vouches for files of another run."""
    import numpy as np

    from auv_env.plots import FIGURES

    metrics = out / "metrics.json"
    if not metrics.is_file():
        return "none", ""
    record = json.loads(metrics.read_text())["provenance"]
    listed = set(record["outputs"])
    with np.load(out / "rollout.npz") as rollout:
        theirs = json.loads(str(rollout["provenance"]))
    if theirs != {k: v for k, v in record.items() if k != "outputs"}:
        return "mixed", "rollout.npz is another run's"
    extra = {p.name for p in out.iterdir() if p.name in FIGURES} - listed
    if extra or not all((out / f).is_file() for f in listed):
        return "mixed", f"files outside the set: {sorted(extra)}"
    return "whole", record["scenario"]


def simulate_kills(work: Path, base: Path) -> list[Trial]:
    trials = []
    # (what, call, the path's part): a stage's files are .simulate-*.tmp/NAME, the set's OUT/NAME
    points = [
        ("staging rollout.npz", "fsync", "/.rollout.npz."),
        ("staging a figure", "fsync", "/.thrust.png."),
        ("staging metrics.json", "fsync", "/.metrics.json."),
        ("moving the set in", "replace", "/OUT/trajectories.png"),
        ("moving metrics.json in", "replace", "/OUT/metrics.json"),
    ]
    for k, (label, call, part) in enumerate(points):
        out = work / f"sim-kill{k}"
        pattern = part.replace("/OUT/", f"/{out.name}/")
        shutil.copytree(base, out)
        argv = ["simulate", "formation", *SIM, "--out", str(out), "--overwrite"]
        code, _ = cli(argv, work, pre=kill_at(call, pattern))
        state, why = set_state(out)
        if code != -signal.SIGKILL:
            outcome, detail = "obscure", f"not killed: exit {code}"
        elif state == "mixed":
            outcome, detail = "silent", why
        elif state == "whole":
            outcome, detail = "typed", f"the {why} set stands whole"
        else:  # no metrics.json: the next run must refuse the directory without --overwrite
            code, err = cli(["simulate", "formation", *SIM, "--out", str(out)], work)
            outcome, detail = error_class(code, err, str(out))
            detail = "no metrics.json; the next run refuses: " + detail
        if outcome == "typed":  # and a complete re-run leaves no stage behind
            cli(["simulate", "formation", *SIM, "--out", str(out), "--overwrite"], work)
            if set_state(out)[0] != "whole" or any(out.glob(".simulate-*")):
                outcome, detail = "silent", "the re-run left a stage or a mixed set"
        trials.append(Trial("kill -9, simulate (in a save)", label, outcome, detail))
    return trials


# ---- a full disk, read-only outputs ------------------------------------------------------------------


class Disk:
    """A small filesystem at ``path`` (a tmpfs, when this process may mount one), else a plain directory
    with a file-size limit for the child."""

    def __init__(self, path: Path, size: int) -> None:
        self.path, self.size = path, size
        path.mkdir(parents=True)
        mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                                 capture_output=True)  # fmt: skip
        self.tmpfs = mounted.returncode == 0

    def fill(self, leave: int) -> str:
        """Leave about ``leave`` bytes free; returns the Python a child runs first (a file-size limit
        where there is no tmpfs)."""
        if not self.tmpfs:
            return f"""
                import resource, signal
                signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
                resource.setrlimit(resource.RLIMIT_FSIZE, ({leave}, {leave}))
            """
        free = shutil.disk_usage(self.path).free
        with open(self.path / "filler", "wb") as f:
            f.write(b"\0" * max(free - leave, 0))
        return ""

    def empty(self) -> None:
        (self.path / "filler").unlink(missing_ok=True)

    def read_only(self, on: bool) -> None:
        if self.tmpfs:
            subprocess.run(["mount", "-o", f"remount,{'ro' if on else 'rw'}", str(self.path)], check=True)
        else:
            self.path.chmod(0o555 if on else 0o755)

    def close(self) -> None:
        if self.tmpfs:
            subprocess.run(["umount", str(self.path)], capture_output=True)


def snapshot(directory: Path) -> dict:
    return {
        p.name: p.read_bytes() for p in directory.iterdir() if p.is_file() and not p.name.endswith(".lock")
    }


def disk_faults(work: Path, base_sim: Path, rng: random.Random, n: int) -> list[Trial]:
    trials = []
    disk = Disk(work / "disk", 8 * 2**20)
    kind = "tmpfs" if disk.tmpfs else "RLIMIT_FSIZE"
    try:
        for k in range(n):  # simulate over a previous set, the disk filling at a random point
            out = disk.path / f"sim{k}"
            shutil.copytree(base_sim, out)
            before = snapshot(out)
            leave = rng.randrange(2_000, 300_000)
            pre = disk.fill(leave)
            code, err = cli(
                ["simulate", "multi_obstacle", *SIM, "--out", str(out), "--overwrite"], work, pre=pre
            )
            disk.empty()
            if code == 0:
                outcome, detail = (
                    ("typed", "fitted") if set_state(out)[0] == "whole" else ("silent", "mixed set")
                )
            elif snapshot(out) != before or any(out.glob(".simulate-*")):
                outcome, detail = "lost", "the previous set changed"
            else:
                outcome, detail = error_class(code, err, str(out))
            trials.append(Trial(f"full disk ({kind})", f"simulate, {leave:,} B free", outcome, detail))
            shutil.rmtree(out)
        for k in range(max(1, n // 2)):  # training: the error names a file; freed, the run resumes
            out = disk.path / f"train{k}"
            leave = rng.randrange(100_000, 1_500_000)
            pre = disk.fill(leave)
            code, err = cli(train_argv(out), work, pre=pre)
            disk.empty()
            outcome, detail = error_class(code, err, str(out))
            if code == 0:
                outcome, detail = "typed", "fitted"
            elif outcome == "typed":
                resumed, why = check_resumable(out, 4)
                if resumed != "typed":
                    outcome, detail = resumed, why
            trials.append(Trial(f"full disk ({kind})", f"train, {leave:,} B free", outcome, detail))
            shutil.rmtree(out, ignore_errors=True)
        out = disk.path / "eval"  # evaluate over a previous table
        argv = ["evaluate", "--policies", "zero", "--scenarios", "formation", "--seeds", "1", "--first-seed",
                "0", "--quiet", "--out", str(out)]  # fmt: skip
        cli(argv, work)
        before = snapshot(out)
        pre = disk.fill(3_000)
        code, err = cli([*argv[:3], "reference", *argv[3:]], work, pre=pre)
        disk.empty()
        outcome, detail = error_class(code, err, str(out))
        if code != 0 and snapshot(out) != before:
            outcome, detail = "lost", "the previous table changed"
        trials.append(Trial(f"full disk ({kind})", "evaluate, 3,000 B free", outcome, detail))
        # read-only outputs: refused before the computation, naming the directory
        ro = disk.path / "ro"
        ro.mkdir()
        disk.read_only(True)
        for label, argv in [
            ("simulate", ["simulate", "multi_obstacle", "--quiet", "--out", str(ro)]),
            ("simulate --video", ["simulate", "formation", "--quiet", "--out", str(work / "v"),
                                  "--video", str(ro / "run.gif")]),
            ("evaluate", ["evaluate", "--policies", "reference", "--scenarios", "formation", "--seeds", "1",
                          "--quiet", "--out", str(ro)]),
            ("train", train_argv(ro)),
        ]:  # fmt: skip
            started = time.perf_counter()
            code, err = cli(argv, work)
            outcome, detail = error_class(code, err, str(ro))
            detail += f" ({time.perf_counter() - started:.1f} s)"
            trials.append(Trial("read-only output", label, outcome, detail))
        disk.read_only(False)
        code, err = cli(["simulate", "formation", "--quiet", "--video", str(work / "run.avi")], work)
        trials.append(
            Trial("read-only output", "simulate --video run.avi", *error_class(code, err, "run.avi"))
        )
    finally:
        disk.close()
    return trials


# ---- corrupt models and TOML -----------------------------------------------------------------------------


def rewritten(model: Path, path: Path, change) -> Path:
    with zipfile.ZipFile(model) as src:
        members = {m: src.read(m) for m in src.namelist()}
    change(members)
    with zipfile.ZipFile(path, "w") as dst:
        for member, data in members.items():
            dst.writestr(member, data)
    return path


def model_faults(work: Path, model: Path, rng: random.Random, n: int) -> list[Trial]:
    data = model.read_bytes()
    cases = {}
    for _k in range(n):
        cut = rng.randrange(0, len(data))
        cases[f"truncated at byte {cut:,}"] = data[:cut]
    for _k in range(n):
        at = rng.randrange(0, len(data) - 64)
        cases[f"64 garbage bytes at {at:,}"] = data[:at] + rng.randbytes(64) + data[at + 64 :]
    members = {
        "auv_env.json not JSON": lambda m: m.update({"auv_env.json": b"{mode: 1"}),
        "auv_env.json a list": lambda m: m.update({"auv_env.json": b"[1, 2]"}),
        "auv_env.json without residual": lambda m: m.update(
            {"auv_env.json": json.dumps({**json.loads(m["auv_env.json"]), "residual": None}).encode()}
        ),
        "data not JSON": lambda m: m.update({"data": b"{]"}),
        "policy.pth garbage": lambda m: m.update({"policy.pth": rng.randbytes(4000)}),
        "policy.pth missing": lambda m: m.pop("policy.pth"),
    }
    for label, change in members.items():
        cases[label] = rewritten(model, work / "member.zip", change).read_bytes()
    cases["empty file"] = b""
    clean = work / "clean-eval"
    argv = ["evaluate", "--scenarios", "formation", "--seeds", "1", "--first-seed", "0", "--quiet"]
    cli([*argv, "--policies", f"residual:{model}", "--out", str(clean)], work)
    trials = []
    for label, content in cases.items():
        path = work / "bad" / "r.1.zip"
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(content)
        out = work / "bad-eval"
        shutil.rmtree(out, ignore_errors=True)
        code, err = cli([*argv, "--policies", f"residual:{path}", "--out", str(out)], work)
        outcome, detail = error_class(code, err, str(path))
        if code == 0:  # a harmless byte (a zip comment, padding): right only if the table is the clean one
            same = (out / "evaluation.csv").read_text() == (clean / "evaluation.csv").read_text()
            outcome, detail = ("typed", "harmless: the same table") if same else ("silent", "another table")
        trials.append(Trial("corrupt model", label, outcome, detail))
    # a corrupt checkpoint state: resume refuses, naming it
    return trials


def toml_faults(work: Path, rng: random.Random, n: int) -> list[Trial]:
    import tomllib

    sources = {
        "train": (ROOT / "training" / "configs" / "residual.toml").read_text(),
        "sweep": (ROOT / "training" / "configs" / "sweep.toml").read_text(),
        "simulate": subprocess.run(
            [sys.executable, "-m", "auv_env.cli", "scenarios", "--toml", "multi_obstacle"],
            capture_output=True,
            text=True,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
            check=True,
        ).stdout,  # fmt: skip
    }
    trials = []
    for command, text in sources.items():
        raw = text.encode()
        cases = {
            "not UTF-8": raw[:40] + b"\xff\xfe" + raw[40:],
            "nested 5,000 deep": b"a = " + b"[" * 5000 + b"]" * 5000,
        }
        while len(cases) < 2 + n:  # truncations and garbage that leave no valid TOML
            cut = rng.randrange(1, len(raw))
            bad = raw[:cut] if len(cases) % 2 else raw[:cut] + b"=[{" + raw[cut:]
            try:
                tomllib.loads(bad.decode("utf-8", "replace"))
            except tomllib.TOMLDecodeError:
                cases[f"{'truncated' if len(cases) % 2 else 'garbage'} at byte {cut:,}"] = bad
        for label, content in cases.items():
            path = work / "toml" / f"{command}.toml"
            path.parent.mkdir(exist_ok=True)
            path.write_bytes(content)
            argv = (
                ["simulate", str(path), "--quiet"]
                if command == "simulate"
                else [command, "--config", str(path)]
            )
            code, err = cli(argv, work / "toml")
            trials.append(Trial("corrupt TOML", f"{command}: {label}", *error_class(code, err, str(path))))
    return trials


# ---- the harness -------------------------------------------------------------------------------------


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer random instants and offsets")
    parser.add_argument("--seed", type=int, default=0, help="draws the instants, offsets and free space")
    parser.add_argument("--show", default="obscure,silent,lost", help="classes to list trial by trial")
    parser.add_argument("--json", default=None, help="also write the trials to this file")
    args = parser.parse_args()
    rng = random.Random(args.seed)
    n = 3 if args.quick else 8
    sys.path.insert(0, str(ROOT))
    started = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="fault-injection-") as tmp:
        work = Path(tmp)
        base_train, base_sim = work / "base", work / "base-sim"
        code, err = cli(train_argv(base_train), work)
        assert code == 0, err
        code, err = cli(["simulate", "multi_obstacle", *SIM, "--out", str(base_sim)], work)
        assert code == 0, err
        trials = training_kills(work, rng, n)
        trials += simulate_kills(work, base_sim)
        trials += disk_faults(work, base_sim, rng, n)
        trials += model_faults(work, base_train / "r.1.zip", rng, 2 * n)
        trials += toml_faults(work, rng, n)
    show = set(args.show.split(","))
    for t in trials:
        if t.outcome in show or "all" in show:
            print(f"{t.outcome:<8} {t.fault}: {t.label}: {t.detail}")
    faults = list(dict.fromkeys(t.fault for t in trials))
    print("\n| fault | tried | typed | obscure | silent | data lost |\n|---|---:|---:|---:|---:|---:|")
    for fault in [*faults, "all"]:
        mine = [t for t in trials if fault in ("all", t.fault)]
        counts = Counter(t.outcome for t in mine)
        name = "**all**" if fault == "all" else fault
        print(f"| {name} | {len(mine)} | " + " | ".join(str(counts[c]) for c in CLASSES) + " |")
    print(f"\n{len(trials)} trials in {time.perf_counter() - started:.0f} s (seed {args.seed})")
    if args.json:
        Path(args.json).write_text(json.dumps([t.__dict__ for t in trials], indent=1))


if __name__ == "__main__":
    main()
