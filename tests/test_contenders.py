"""Every contender through one interface: built from its spec by ``make_contender``, acting like the
hand-driven residual path it replaced, in its declared units; bad specs named; no import cycle in
``training/``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import auv_env
from auv_env.world.state import FleetState
from training.contender import SPEC_FORMS, UNITS, Contender, Seen, SpecError, env_action, parse_spec

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "training" / "models"
SPECS = (
    "reference",
    "filtered",
    "zero",
    f"residual:{MODELS / 'residual_robust' / 'seed0.zip'}",
    f"residual:{MODELS / 'residual' / 'seed0.zip'}",
    f"ppo:{MODELS / 'plain_field' / 'seed0.zip'}",
)


def _old_actions(spec: str, scenario: str, seed: int, steps: int) -> list[np.ndarray]:
    """The env actions of the hand-driven loop ``training/evaluate.py`` ran before contenders (0.11.0):
    base actions, gate, frames, history, actor and applied action, one call each, every step."""
    from baselines.state_filter import ACCELERATION_NOISE, ANGULAR_ACCELERATION_NOISE
    from training.checkpoint import read_metadata
    from training.contenders import deterministic_actor
    from training.residual import History, ResidualAdapter, ResidualSpec

    env = auv_env.parallel_env(scenario)
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents
    model = None
    if spec == "reference":
        rspec = ResidualSpec(base="reference")
    elif spec == "filtered":
        rspec = ResidualSpec(base="filtered", filter_noise=(ACCELERATION_NOISE, ANGULAR_ACCELERATION_NOISE))
    elif spec == "zero":
        rspec = None
    else:
        from stable_baselines3 import PPO

        path = Path(spec.partition(":")[2])
        rspec, model = ResidualSpec.from_metadata(read_metadata(path)), PPO.load(path, device="cpu")
    adapter = None if rspec is None else ResidualAdapter(rspec, env.scenario, env.action_scale, env.layout)
    memory = None if adapter is None else adapter.initial_memory(1)
    actor = None if model is None else deterministic_actor(model)
    history = History(1 if rspec is None else rspec.history)
    out = []
    for _ in range(steps):
        if adapter is None:
            action = np.zeros((len(agents), 6))
        else:
            seen = np.stack([obs[a] for a in agents])
            state = env.perceived_state()
            batch = type(state)(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
            base, memory = adapter.base_actions(batch, memory)
            gate = adapter.gate(memory, seen[None])
            base, gate = base[0], None if gate is None else gate[0]
            residual = np.zeros((len(agents), 6))
            if actor is not None:
                frames = adapter.frames(seen, base, gate)
                x = history.start(frames) if history.frames is None else history.push(frames)
                residual = actor(x)
            action = adapter.applied(base, residual, gate)
        out.append(action)
        obs, *_ = env.step({a: np.asarray(action[i], dtype=np.float64) for i, a in enumerate(agents)})
    return out


def _new_actions(spec: str, scenario: str, seed: int, steps: int) -> tuple[list[np.ndarray], Contender]:
    from training.contenders import make_contender

    env = auv_env.parallel_env(scenario)
    obs, _ = env.reset(seed=seed)
    agents = env.possible_agents
    contender = make_contender(spec, env)
    memory = contender.initial_memory(1)
    out = []
    for _ in range(steps):
        state = env.perceived_state()
        batch = type(state)(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
        action, memory = contender.act(Seen(batch, np.stack([obs[a] for a in agents])[None]), memory)
        assert action.shape == (1, len(agents), 6)
        action = env_action(action[0], contender.units, env.action_scale)
        out.append(action)
        obs, *_ = env.step({a: np.asarray(action[i], dtype=np.float64) for i, a in enumerate(agents)})
    return out, contender


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.split("models/")[-1])
def test_each_contender_acts_as_the_hand_driven_path_did(spec):
    pytest.importorskip("stable_baselines3")
    # moving_obstacle_disturbed, seed 1: an obstacle is sensed at step 10, so residual_robust's
    # obstacle gate opens within these steps and its residual acts
    old = _old_actions(spec, "moving_obstacle_disturbed", 1, 16)
    new, contender = _new_actions(spec, "moving_obstacle_disturbed", 1, 16)
    assert isinstance(contender, Contender) and contender.units in UNITS
    assert contender.units == ("normalised" if ":" in spec else "wrench")
    for k, (a, b) in enumerate(zip(old, new, strict=True)):
        assert np.array_equal(a, b), f"step {k}"  # bit for bit
    if ":" in spec:  # a learned one's own action, not its base's alone
        reference = _new_actions("reference", "moving_obstacle_disturbed", 1, 16)[0]
        assert any(not np.array_equal(a, b) for a, b in zip(new, reference, strict=True))


#: Per-episode figures written by ``auv-env study run --test-seeds 1 --contenders reference filtered
#: residual_robust`` at c843188 (before contenders): multi_obstacle_disturbed, test seed 7100.
ON_RECORD = {
    "reference": (1.6590262903914328, 2612.5515729709646, 0.0, 0.0, 0.5906876542003157, 50.0),
    "filtered": (1.715663763515422, 1948.9226629873926, 0.0, 0.0, 0.5783998136331348, 49.800000000000004),
    f"residual:{MODELS / 'residual_robust' / 'seed0.zip'}": (
        0.17633832236232155,
        692.2874863369263,
        0.0,
        0.0,
        1.6195240152417147,
        49.900000000000006,
    ),
}


@pytest.mark.parametrize("spec", ON_RECORD, ids=lambda s: s.split("models/")[-1])
def test_the_numbers_on_record_stay_bit_for_bit(spec):
    pytest.importorskip("stable_baselines3")
    from training.contenders import load_contender
    from training.episodes import run_episode

    m = run_episode(load_contender(spec), "multi_obstacle_disturbed", 7100)
    keys = ("rms_formation_error", "effort", "collisions", "failed", "min_clearance", "time_to_formation")
    assert tuple(float(m[k]) for k in keys) == ON_RECORD[spec]


def test_a_scripted_contender_acts_on_a_batch_as_on_each_episode_alone():
    from training.contenders import make_contender

    scenario = auv_env.load_scenario("multi_obstacle")
    states = []
    for seed in (0, 1):
        env = auv_env.parallel_env("multi_obstacle")
        env.reset(seed=seed)
        states.append(env.perceived_state())
    batch = type(states[0])(
        np.array([s.t for s in states]), *(np.stack(a) for a in zip(*(s[1:] for s in states), strict=True))
    )
    for spec in ("reference", "filtered", "zero"):
        contender = make_contender(spec, scenario)  # a Scenario is enough for a scripted contender
        both, _ = contender.act(Seen(batch), contender.initial_memory(2))
        for e, state in enumerate(states):
            one = type(state)(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
            alone, _ = contender.act(Seen(one), contender.initial_memory(1))
            assert np.array_equal(both[e], alone[0]), spec


@pytest.mark.parametrize(
    "spec",
    ["", "residual", "residual:", "ppo", "sac:model.zip", "reference:model.zip", "Reference", 3],
)
def test_a_bad_spec_is_a_typed_error_naming_the_valid_forms(spec):
    with pytest.raises(SpecError) as err:
        parse_spec(spec)
    assert isinstance(err.value, ValueError)  # the CLI reports it as bad input (exit status 2)
    if spec != "reference:model.zip":
        assert SPEC_FORMS in str(err.value)


def test_specs_parse_with_their_old_names():
    from auv_env.sim import ALIASES as SIMULATOR_ALIASES
    from training.contender import ALIASES

    assert ALIASES == SIMULATOR_ALIASES  # the same old names as the simulator's registry
    assert parse_spec("consensus_gyro") == parse_spec("reference")
    assert parse_spec("none").kind == "zero"
    parsed = parse_spec("residual:training/models/residual/seed0")
    assert parsed.kind == "residual" and parsed.path == Path("training/models/residual/seed0")
    assert str(parsed) == "residual:training/models/residual/seed0"


def test_a_learned_contender_refuses_a_step_without_observations():
    pytest.importorskip("stable_baselines3")
    from training.contenders import make_contender

    env = auv_env.parallel_env("random_field")
    env.reset(seed=0)
    contender = make_contender(SPECS[3], env)
    state = env.perceived_state()
    one = type(state)(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
    with pytest.raises(ValueError, match="reads the env's observation"):
        contender.act(Seen(one), contender.initial_memory(1))


def test_env_action_keeps_each_contenders_units():
    scale = np.array([1.0, 2.0, 4.0, 10.0, 20.0, 40.0])
    wrench = np.array([0.5, -1.0, 8.0, 5.0, -10.0, 0.0])
    assert np.array_equal(env_action(wrench, "wrench", scale), np.clip(wrench / scale, -1, 1))
    assert np.array_equal(env_action(wrench, "normalised", scale), np.clip(wrench, -1, 1))
    with pytest.raises(ValueError, match="units"):
        env_action(wrench, "newtons", scale)


def test_simulate_flies_a_learned_contender_as_the_env_does():
    """``simulate(..., "residual:PATH")`` is the ParallelEnv's episode under the same contender, bit
    for bit (the whole package's import graph: tests/test_imports.py)."""
    from training.contenders import make_contender

    spec = f"residual:{MODELS / 'residual_robust' / 'seed0.zip'}"
    rollout = auv_env.simulate("multi_obstacle_disturbed", spec, duration=2.0, seed=4)
    env = auv_env.parallel_env("multi_obstacle_disturbed")
    obs, _ = env.reset(seed=4)
    contender, agents = make_contender(spec, env), env.possible_agents
    memory = contender.initial_memory(1)
    for step in range(20):
        state = env.perceived_state()
        batch = FleetState(np.array([state.t]), *(np.asarray(a)[None] for a in state[1:]))
        action, memory = contender.act(Seen(batch, np.stack([obs[a] for a in agents])[None]), memory)
        assert rollout.pose[step].tobytes() == env.fleet_state().pose.tobytes()
        obs = env.step({a: action[0, i] for i, a in enumerate(agents)})[0]
    assert rollout.pose[20].tobytes() == env.fleet_state().pose.tobytes()
    applied = np.clip(action[0], -1, 1) * env.action_scale
    np.testing.assert_array_equal(
        rollout.wrench[19],
        np.clip(applied, -env.scenario.vehicle.saturation, env.scenario.vehicle.saturation),
    )
    with pytest.raises(SpecError, match="takes no model"):
        auv_env.simulate("multi_obstacle", "filtered:x.zip", duration=1.0)


def test_specs_and_config_schemas_import_no_learning_library():
    """The CLI parses a spec and refuses a bad training or sweep file before torch, SB3 or Ray load."""
    code = (
        "import sys, training.contender, training.train_config, training.sweep_config\n"
        "heavy = [m for m in ('torch', 'stable_baselines3', 'ray', 'matplotlib') if m in sys.modules]\n"
        "assert not heavy, heavy"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)
