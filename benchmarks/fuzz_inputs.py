"""Bad input and faults, tried as a careful user would: how does each one end?

    python benchmarks/fuzz_inputs.py [--jobs 2] [--only SUBSTRING] [--show typed,obscure,...]

Each case runs in a fresh process (a crash or a hang cannot take the harness with it) and is classed:

* ``typed``: the right outcome. For the CLI, a non-zero exit with a one-line ``error:`` message and no
  traceback; for the API, a ``ValueError`` / ``TypeError`` / ``IndexError`` / ``RuntimeError`` raised by
  this package's own code (not a message leaking from NumPy, numba or SB3). Cases whose right outcome is
  a valid result (a copy that can be edited safely) count here when the result is right.
* ``obscure``: an error, but the wrong one: a traceback, another library's message, an unexpected type.
* ``silent``: accepted: exit 0 / no exception for an input that is wrong, or a wrong result.
* ``crash``: the process died on a signal or did not finish within the timeout.

The table's counts are the figures of the reliability issue's closing note.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMEOUT = 60.0
OURS = (str(ROOT / "auv_env"), str(ROOT / "baselines"), str(ROOT / "training"))
#: messages that come from NumPy's or Python's internals even when raised through our frames
FOREIGN = (
    "could not broadcast",
    "operands could not",
    "could not convert",
    "setting an array element",
    "object is not iterable",
    "unhashable",
    "has no attribute",
    "not supported between",
    "log-scaled",
    "Unexpected observation shape",
    "Int value is too large",
)

# ---- the cases ------------------------------------------------------------------------------------
# (label, kind, payload, expect): kind "cli" runs `python -m auv_env.cli *payload` in a fresh directory;
# kind "py" executes payload; expect "error" (the input is wrong) or "ok" (a valid result is right, and
# the payload asserts it).
SIM = ["simulate", "formation", "--duration", "1", "--no-figures", "--quiet"]
TRAIN = ["train", "--config", str(ROOT / "training/configs/residual.toml"), "--quiet", "--set", "out=t"]
CASES: list[tuple[str, str, object, str]] = []


def cli(label, *argv, expect="error"):
    CASES.append((label, "cli", list(argv), expect))


def py(label, code, expect="error"):
    CASES.append((label, "py", textwrap.dedent(code), expect))


# the scenario loader through --set
for key, value in [
    ("auv.0.rotvec", "[1e300,0,0]"),
    ("auv.0.position", "[1e39,0,-5]"),
    ("auv.0.twist", "[1e300,0,0,0,0,0]"),
    ("formation.slots.1.position", "[1e300,0,0]"),
    ("formation.slots.1.position", "[0,0,0]"),  # duplicate of slot 0
    ("vehicle.damping", "[1e300,1,1,1,1,1]"),
    ("vehicle.mass", "[1e300,1,1]"),
    ("vehicle.inertia", "[1e-300,1,1]"),
    ("physics_dt", "1e-9"),
    ("physics_dt", "1e-308"),
    ("control_dt", "1e308"),
    ("duration", "1e308"),
    ("controller.k1", "99999999999999999999"),
    ("controller.k1", "1e300"),
    ("controller.avoidance_plane", "[1,2]"),
    ("controller.virtual_twin", "1"),
    ("disturbance.current", "[true,0,0]"),
    ("disturbance.current", "[1e300,0,0]"),
    ("disturbance.pose_noise", "1e300"),
    ("name.x.y", "1"),
    ("auv.9.position", "[0,0,0]"),
    ("nonsense", "1"),
]:
    cli(f"simulate --set {key}={value}", *SIM, "--set", f"{key}={value}")
for key, value in [
    ("obstacle.0.velocity", "[1e308,0,0]"),
    ("obstacle.0.radius", "1e300"),
    ("obstacle.0.center", "[1e300,0,0]"),
]:
    cli(
        f"simulate moving_obstacle --set {key}={value}",
        "simulate",
        "moving_obstacle",
        "--duration",
        "2",
        "--no-figures",
        "--quiet",
        "--set",
        f"{key}={value}",
    )
for label, adjacency in [
    ("no spanning tree", "[[0,1,0],[1,0,0],[0,0,0]]"),
    ("no edges", "[[0,0,0]]*3"),
    ("negative weight", "[[0,-1,1],[1,0,1],[1,1,0]]"),
]:
    py(
        f"formation.adjacency: {label}",
        textwrap.dedent(f"""\
        import auv_env
        from auv_env.world.scenario import _read_raw, scenario_from_dict
        raw = _read_raw("formation"); del raw["formation"]["topology"]
        raw["formation"]["adjacency"] = {adjacency}
        scenario_from_dict(raw)
        """),
    )
cli("simulate --duration 1e308", "simulate", "formation", "--duration", "1e308", "--quiet", "--no-figures")
cli("simulate --duration 1e12", "simulate", "formation", "--duration", "1e12", "--quiet", "--no-figures")
cli("simulate --duration 0.25", "simulate", "formation", "--duration", "0.25", "--quiet", "--no-figures")
cli("simulate --duration -1", "simulate", "formation", "--duration", "-1", "--quiet")
cli("simulate --duration nan", "simulate", "formation", "--duration", "nan", "--quiet")
cli("simulate --seed -1", *SIM, "--seed", "-1")
cli("simulate unknown scenario", "simulate", "no_such_scenario", "--quiet")
cli("simulate --policy bogus", *SIM, "--policy", "bogus")
cli(
    "simulate diverging (tiny mass)",
    "simulate",
    "formation",
    "--quiet",
    "--no-figures",
    "--duration",
    "5",
    "--set",
    "vehicle.mass=[1e-9,1e-9,1e-9]",
    "--set",
    "vehicle.inertia=[1e-9,1e-9,1e-9]",
)
cli("simulate --out /dev/full/x", *SIM, "--out", "/dev/full/x")
cli("simulate --out /proc/auv", *SIM, "--out", "/proc/auv")
cli("simulate --out an existing file", *SIM, "--out", str(ROOT / "README.md"))
cli(
    "simulate random_field --set random_field.spacing=0",
    "simulate",
    "random_field",
    "--quiet",
    "--no-figures",
    "--duration",
    "1",
    "--set",
    "random_field.spacing=0",
)
cli("simulate --set without =", *SIM, "--set", "controller.k1")
# training
cli("train without --config", "train", "--quiet", "--set", "out=t", "--set", "total_timesteps=0")
cli("train --config missing.toml", "train", "--config", "missing.toml", "--quiet")
for setting in [
    "ppo=5",
    "ppo={n_steps=0}",
    "ppo={bogus=1}",
    "checkpoint_every=-10",
    "total_timesteps=-5",
    "total_timesteps=1.5",
    "name=",
    "name=../../x",
    "n_episodes=0",
    "beta=nan",
    "seed=-1",
    "mode=bogus",
    "scenario=no_such",
    "policy={net_arch=5}",
    "random_field={spacing=0}",
]:
    cli(f"train --set {setting}", *TRAIN, "--set", setting)
cli("train --out /dev/full/x", *TRAIN[:-2], "--set", "out='/dev/full/x'", "--set", "total_timesteps=64")
# evaluation
cli("evaluate --seeds 0", "evaluate", "--seeds", "0", "--quiet", "--out", "e")
cli("evaluate --seeds -3", "evaluate", "--seeds", "-3", "--quiet", "--out", "e")
cli("evaluate unknown policy", "evaluate", "--policies", "bogus", "--seeds", "1", "--quiet", "--out", "e")
cli("evaluate missing model", "evaluate", "--policies", "residual:nope.zip", "--seeds", "1", "--quiet")
cli(
    "evaluate plain model as residual",
    "evaluate",
    "--policies",
    f"residual:{ROOT / 'training/models/plain_field/seed0.zip'}",
    "--scenarios",
    "formation",
    "--seeds",
    "1",
    "--quiet",
    "--out",
    "e",
)
cli("evaluate unknown scenario", "evaluate", "--scenarios", "no_such", "--seeds", "1", "--quiet")
cli(
    "evaluate --out /dev/full/x",
    "evaluate",
    "--scenarios",
    "formation",
    "--seeds",
    "1",
    "--quiet",
    "--out",
    "/dev/full/x",
)

# the library
ENV = "import auv_env, numpy as np\n"
# past 2^52 rad float64 cannot tell whole turns apart: an error is right, a NaN or a made-up rotation not
py(
    "lie.so3_exp huge angle",
    "from auv_env import lie; import numpy as np\nlie.so3_exp(np.array([1e155, 0, 0]))",
)
py(
    "lie.se3_exp huge angle",
    "from auv_env import lie; import numpy as np\nlie.se3_exp(np.array([1e155, 0, 0, 1, 0, 0]))",
)
py("lie.so3_exp complex", "from auv_env import lie; import numpy as np\nlie.so3_exp(np.array([1j, 0, 0]))")
py("lie.so3_exp strings", "from auv_env import lie\nlie.so3_exp(['1', '0', '0'])")
py("lie.so3_exp nan", "from auv_env import lie\nlie.so3_exp([float('nan'), 0, 0])")
py("lie.so3_exp wrong shape", "from auv_env import lie\nlie.so3_exp([1.0, 0])")
py("lie.se3_log non-SE(3)", "from auv_env import lie; import numpy as np\nlie.se3_log(np.ones((4, 4)))")
for kw in [
    "formation_weight=1e308",
    "collision_penalty=-1",
    "action_scale=[1,2]",
    "action_scale=[[1]*6]*7",
    "max_cycles=0",
    "max_cycles=1.5",
    "duration=0.25",
    "n_obstacle_observations=-1",
    "sensing_range=float('nan')",
    "render_mode='bogus'",
]:
    py(f"parallel_env({kw})", ENV + f"auv_env.parallel_env('multi_obstacle', {kw})")
py(
    "parallel_env step before reset",
    ENV + "env = auv_env.parallel_env('formation')\nenv.step({a: np.zeros(6) for a in env.possible_agents})",
)
py(
    "parallel_env unknown agent",
    ENV + "env = auv_env.parallel_env('formation'); env.reset(seed=0)\nenv.step({'auv_9': np.zeros(6)})",
)
py(
    "parallel_env NaN action",
    ENV + "env = auv_env.parallel_env('formation'); env.reset(seed=0)\n"
    "env.step({a: np.full(6, np.nan) for a in env.agents})",
)
py("parallel_env seed=1.5", ENV + "auv_env.parallel_env('formation').reset(seed=1.5)")
py(
    "gymnasium numpy-integer seed",
    "import gymnasium as gym, numpy as np, auv_env\n"
    "gym.make('auv_env/AUVFormation-v3').reset(seed=np.int64(3))",
    expect="ok",
)
py(
    "perceived_state is a copy",
    ENV + "from auv_env.env.batched import BatchedFleet\n"
    "b = BatchedFleet('formation', 2); b.reset(seeds=0)\n"
    "p = b.perceived_state(0); p.pose[0, 0, 3] += 1000\nassert b.state(0).pose[0, 0, 3] < 100",
    expect="ok",
)
py(
    "StepResult.obs cannot be edited into the batch",
    ENV + "from auv_env.env.batched import BatchedFleet\n"
    "b = BatchedFleet('formation', 2); b.reset(seeds=0)\n"
    "r = b.step(np.zeros((2, 3, 6)))\n"
    "try:\n    r.obs[:] = 1e9\nexcept ValueError:\n    pass  # read-only: the right outcome\n"
    "obs = b.reset(episodes=[0])\n"
    "assert abs(obs).max() < 1e8",
    expect="ok",
)
py(
    "ParallelEnv.perceived_state is a copy",
    ENV + "env = auv_env.parallel_env('formation'); env.reset(seed=0)\n"
    "env.perceived_state().pose[0, 0, 3] += 1000\nassert env.fleet_state().pose[0, 0, 3] < 100",
    expect="ok",
)
for call in [
    "b.reset(seeds=1.5)",
    "b.reset(seeds=True)",
    "b.reset(episodes=[0, 0])",
    "b.reset(episodes=[0.5])",
    "b.reset(seeds=[1, 2, 3])",
    "b.step(np.zeros((2, 3)))",
]:
    py(
        f"BatchedFleet.{call[2:]}",
        ENV + "from auv_env.env.batched import BatchedFleet\n"
        f"b = BatchedFleet('formation', 2)\nb.reset(seeds=0) if 'reset' not in {call!r} else None\n{call}",
    )
py(
    "BatchedFleet failing auto-reset: the step stands, the next changes nothing",
    ENV
    + textwrap.dedent("""\
    import pickle
    from auv_env.env.batched import BatchedFleet
    from auv_env.world.scenario import ScenarioError
    b = BatchedFleet('random_field', 4, random_field={'n_obstacles': 12, 'max_tries': 5, 'corridor': 20.0},
                     max_cycles=2)
    for seed in range(200):
        try:
            b.reset(seeds=seed)
            break
        except ScenarioError:
            continue
    a = np.zeros((4, b.n_auvs, 6))
    for _ in range(100):
        if b.step(a).reset_error is not None:
            break
    before = pickle.dumps(b)
    try:
        b.step(a)
    except ScenarioError:
        assert pickle.dumps(b) == before
    else:
        raise AssertionError("stepped past episodes that could not restart")
    """),
    expect="ok",
)
py(
    "metrics.json strict JSON",
    textwrap.dedent("""\
    import json
    from auv_env.cli import main
    assert main(["simulate", "formation", "--duration", "1", "--quiet", "--no-figures", "--out", "m"]) == 0
    json.loads(open("m/metrics.json").read(), parse_constant=lambda c: 1 / 0)  # NaN or Infinity: an error
    """),
    expect="ok",
)
py(
    "scenario name shadowed by a directory",
    textwrap.dedent("""\
    import os, tempfile, auv_env
    os.chdir(tempfile.mkdtemp()); os.mkdir('formation')
    assert auv_env.load_scenario('formation').name == 'formation'
    """),
    expect="ok",
)
py(
    "random_field(spacing=0)",
    "from auv_env.world.random_field import random_field\nrandom_field(0, spacing=0)",
)


# ---- running ---------------------------------------------------------------------------------------
PY_WRAPPER = r"""
import json, sys, traceback
code = sys.stdin.read()
def report(outcome, err=None):
    d = {"outcome": outcome}
    if err is not None:
        tb = traceback.extract_tb(err.__traceback__)
        d.update(type=type(err).__name__, msg=str(err)[:300], where=tb[-1].filename if tb else "",
                 typed=isinstance(err, (ValueError, TypeError, LookupError, RuntimeError)))
    print("FUZZ " + json.dumps(d))
try:
    exec(compile(code, "<case>", "exec"), {"__name__": "__case__"})
except AssertionError as err:
    report("assert", err)
except BaseException as err:
    report("raised", err)
else:
    report("ok")
"""


def run_case(case, workdir: Path) -> dict:
    label, kind, payload, expect = case
    env = {**os.environ, "PYTHONPATH": str(ROOT), "AUV_ENV_THREADS": "1"}
    cwd = tempfile.mkdtemp(dir=workdir)
    if kind == "cli":
        cmd, stdin = [sys.executable, "-m", "auv_env.cli", *payload], None
    else:
        cmd, stdin = [sys.executable, "-c", PY_WRAPPER], payload
    try:
        p = subprocess.run(
            cmd, input=stdin, capture_output=True, text=True, timeout=TIMEOUT, cwd=cwd, env=env
        )
    except subprocess.TimeoutExpired:
        return {"label": label, "class": "crash", "detail": f"no result within {TIMEOUT:.0f} s"}
    if p.returncode < 0:
        return {"label": label, "class": "crash", "detail": f"killed by signal {-p.returncode}"}
    err_lines = [line for line in p.stderr.strip().splitlines() if line.strip()]
    if kind == "cli":
        if p.returncode == 0:
            return {"label": label, "class": "typed" if expect == "ok" else "silent", "detail": "exit 0"}
        last = err_lines[-1] if err_lines else ""
        ok = (
            "Traceback" not in p.stderr
            and "error" in last
            and len(last) < 400
            and not any(f in last for f in FOREIGN)
        )
        return {"label": label, "class": "typed" if ok else "obscure", "detail": last[:200]}
    lines = [line for line in p.stdout.splitlines() if line.startswith("FUZZ ")]
    if not lines:
        return {"label": label, "class": "crash", "detail": (err_lines or ["exit without a result"])[-1]}
    r = json.loads(lines[-1][5:])
    if r["outcome"] == "ok":
        return {"label": label, "class": "typed" if expect == "ok" else "silent", "detail": "no error"}
    if r["outcome"] == "assert":
        return {"label": label, "class": "silent", "detail": "wrong result: " + r["msg"]}
    detail = f"{r['type']}: {r['msg']}"
    if expect == "ok":  # a valid result was the right outcome
        return {"label": label, "class": "obscure", "detail": detail[:200]}
    ours = r["where"].startswith(OURS) and not any(f in r["msg"] for f in FOREIGN)
    return {"label": label, "class": "typed" if r["typed"] and ours else "obscure", "detail": detail[:200]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--only", default=None, help="run the cases whose label contains this")
    parser.add_argument("--show", default="obscure,silent,crash", help="classes to list case by case")
    parser.add_argument("--json", default=None, help="also write the results to this file")
    args = parser.parse_args()
    cases = [c for c in CASES if args.only is None or args.only in c[0]]
    with tempfile.TemporaryDirectory() as workdir, ThreadPoolExecutor(args.jobs) as pool:
        results = list(pool.map(lambda c: run_case(c, Path(workdir)), cases))
    show = set(args.show.split(","))
    for r in results:
        if r["class"] in show:
            print(f"{r['class']:<8} {r['label']}: {r['detail']}")
    counts = Counter(r["class"] for r in results)
    print("\n| tried | typed | obscure | silent | crash |\n|---:|---:|---:|---:|---:|")
    print(
        f"| {len(results)} | "
        + " | ".join(str(counts[c]) for c in ("typed", "obscure", "silent", "crash"))
        + " |"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
