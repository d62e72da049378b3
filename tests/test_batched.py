"""The batched simulator and its SB3 VecEnv: equivalence with auv_formation_v3, VecEnv contract, bad input."""

import copy
import pickle
import warnings

import numpy as np
import pytest

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.env.core import REWARD_TERMS
from auv_env.env.settings import EnvSettings
from auv_env.metrics import rollout_metrics
from auv_env.world.scenario import ScenarioError, scenario_from_dict
from auv_env.world.state import FleetState
from training.vec_env import AUVFormationVecEnv

FIELD = {"n_auvs": 3, "n_obstacles": 4, "duration": 3.0}  # 30 steps: the runs below cross resets
_DISTURBED = auv_env.load_scenario("multi_obstacle_disturbed").raw
DISTURBED_FIELD = {**FIELD, "vehicle": _DISTURBED["vehicle"], "disturbance": _DISTURBED["disturbance"]}


@pytest.mark.parametrize(
    "scenario, n_episodes, kwargs",
    [
        ("random_field", 3, {"random_field": FIELD}),
        ("random_field", 20, {"random_field": FIELD}),
        ("random_field", 4, {"random_field": DISTURBED_FIELD}),
        ("multi_obstacle", 20, {"max_cycles": 12}),
        ("multi_obstacle_disturbed", 4, {"max_cycles": 12}),
    ],
    ids=["serial", "parallel", "disturbed", "one-scenario", "one-scenario-disturbed"],
)  # kernels; noise and current draws; restarts by new fields (in Python) and by one scenario (in the step)
def test_episode_e_reproduces_a_single_env_step_for_step(scenario, n_episodes, kwargs):
    seeds = [100 + e for e in range(n_episodes)]
    fleet = BatchedFleet(scenario, n_episodes, **kwargs)
    obs = fleet.reset(seeds=seeds)
    envs = [auv_env.parallel_env(scenario, **kwargs) for _ in range(n_episodes)]
    singles = [env.reset(seed=s)[0] for env, s in zip(envs, seeds, strict=True)]
    rng = np.random.default_rng(0)
    for e in range(n_episodes):
        assert np.array_equal(obs[e], np.stack(list(singles[e].values())))
    ended = 0
    for _ in range(75):
        actions = rng.uniform(-0.3, 0.3, (n_episodes, 3, 6)).astype(np.float32)
        result = fleet.step(actions)
        for e, env in enumerate(envs):
            o, r, terms, truncs, _ = env.step({a: actions[e, i] for i, a in enumerate(env.possible_agents)})
            assert np.array_equal(result.reward[e], [r[a] for a in env.possible_agents])
            assert result.terminated[e] == terms["auv_0"] and result.truncated[e] == truncs["auv_0"]
            if not env.agents:  # both restart; the batch reports the last observation apart
                ended += 1
                assert np.array_equal(result.final_obs[e], np.stack(list(o.values())))
                seen, final = env.perceived_state(), result.final_perceived[e]  # before the restart
                assert final.t == seen.t > 0
                assert np.array_equal(final.pose, seen.pose) and np.array_equal(final.twist, seen.twist)
                assert not np.shares_memory(final.pose, fleet.pose)  # copied before the restart
                o, _ = env.reset()
            assert np.abs(fleet.pose[e] - env.fleet_state().pose).max() < 1e-9
            assert np.array_equal(result.obs[e], np.stack(list(o.values())))
    assert ended >= 2 * n_episodes
    assert set(result.final_perceived) == set(result.final_obs)


def test_reset_of_a_subset_leaves_the_others():
    fleet = BatchedFleet("multi_obstacle", 4)
    fleet.reset(seeds=0)
    for _ in range(5):
        fleet.step(np.zeros((4, 3, 6), np.float32))
    before = fleet.pose.copy()
    fleet.reset(episodes=[1, 3])
    assert np.array_equal(fleet.pose[[0, 2]], before[[0, 2]])
    assert np.array_equal(fleet.pose[1], auv_env.load_scenario("multi_obstacle").initial_pose)
    assert fleet.steps.tolist() == [5, 0, 5, 0]


def test_bad_input_is_typed_and_leaves_the_state_untouched():
    fleet = BatchedFleet("multi_obstacle", 2)
    with pytest.raises(RuntimeError, match="reset"):
        fleet.step(np.zeros((2, 3, 6)))
    fleet.reset(seeds=1)
    snapshot = pickle.dumps((fleet.pose, fleet.twist, fleet.t, fleet.steps))
    for bad, error in (
        (np.zeros((2, 3, 5)), ValueError),
        (np.zeros((3, 3, 6)), ValueError),
        (np.full((2, 3, 6), np.nan), ValueError),
        (np.zeros((2, 3, 6), dtype=np.int32), TypeError),
    ):
        with pytest.raises(error):
            fleet.step(bad)
    with pytest.raises(IndexError, match="do not exist"):
        fleet.reset(episodes=[0, 2])
    with pytest.raises(ValueError, match="seeds"):
        fleet.reset(episodes=[0], seeds=[-3])
    assert pickle.dumps((fleet.pose, fleet.twist, fleet.t, fleet.steps)) == snapshot
    for n in (0, -1, 2.5, True):
        with pytest.raises(ValueError, match="n_episodes"):
            BatchedFleet("multi_obstacle", n)


# ---- the SB3 VecEnv ----------------------------------------------------------------------------------
def test_vecenv_shapes_truncation_and_terminal_observation():
    venv = AUVFormationVecEnv("random_field", 4, random_field=FIELD)
    assert venv.num_envs == 12 and venv.observation_space.shape == (venv.fleet.layout.size,)
    venv.seed(5)
    obs = venv.reset()
    assert obs.shape == (12, venv.observation_space.shape[0]) and obs.dtype == np.float32
    for _ in range(30):
        obs, rewards, dones, infos = venv.step(np.zeros((12, 6), np.float32))
        assert rewards.shape == (12,) and dones.dtype == bool and len(infos) == 12
    # the 3 s episodes end at step 30 together: truncated, with the terminal observation reported
    assert dones.all()
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["terminal_observation"].shape == obs.shape[1:] for i in infos)
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])  # obs is the new episode's


def test_vecenv_seeding_is_reproducible():
    def first_obs(seed):
        venv = AUVFormationVecEnv("random_field", 3, random_field=FIELD)
        venv.seed(seed)
        return venv.reset()

    assert np.array_equal(first_obs(3), first_obs(3))
    assert not np.array_equal(first_obs(3), first_obs(4))
    with pytest.raises(ValueError, match="seed"):
        AUVFormationVecEnv("random_field", 2).seed(-1)


def test_vecenv_rejects_bad_actions():
    venv = AUVFormationVecEnv("multi_obstacle", 2)
    venv.reset()
    with pytest.raises(ValueError, match="shape"):
        venv.step_async(np.zeros((5, 6)))
    with pytest.raises(ValueError, match="non-finite"):
        venv.step_async(np.full((6, 6), np.inf))
    with pytest.raises(RuntimeError, match="step_async"):
        venv.step_wait()


def test_short_ppo_run_on_the_vecenv():
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    venv = VecMonitor(AUVFormationVecEnv("random_field", 8, random_field=FIELD))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=128, n_epochs=2, seed=0, verbose=0)
        model.learn(2 * 32 * venv.num_envs)
    assert model.num_timesteps >= 2 * 32 * venv.num_envs
    action, _ = model.predict(venv.reset(), deterministic=True)
    assert action.shape == (venv.num_envs, 6)


def test_a_pickled_batch_of_random_fields_continues_identically():
    fleet = BatchedFleet("random_field", 4, random_field=FIELD)
    fleet.reset(seeds=1)
    rng = np.random.default_rng(0)
    for _ in range(3):
        fleet.step(rng.uniform(-1, 1, (4, 3, 6)))
    copy = pickle.loads(pickle.dumps(fleet))
    resets = 0
    for _ in range(40):  # past several resets, which draw from the copied generators
        a = rng.uniform(-1, 1, (4, 3, 6))
        mine, theirs = fleet.step(a), copy.step(a)
        assert np.array_equal(mine.obs, theirs.obs) and np.array_equal(mine.reward, theirs.reward)
        resets += len(mine.final_obs)
    assert resets >= 4


def test_actions_of_any_float_dtype_or_layout_step_alike():
    rng = np.random.default_rng(3)
    base = rng.uniform(-1.5, 1.5, (2, 3, 6)).astype(np.float16)  # some beyond the clip
    strided = np.zeros((2, 3, 12))
    strided[:, :, ::2] = base
    results = []
    for actions in (base, base.astype(np.float32), base.astype(np.longdouble), strided[:, :, ::2]):
        fleet = BatchedFleet("multi_obstacle", 2)
        fleet.reset(seeds=0)
        results.append(fleet.step(actions))
    for r in results[1:]:
        assert np.array_equal(r.obs, results[0].obs) and np.array_equal(r.reward, results[0].reward)
    with pytest.raises(ValueError, match=r"episode\(s\) \[1\]"):
        bad = base.astype(np.float64)
        bad[1, 2, 0] = np.inf
        fleet.step(bad)


def test_reseeding_some_episodes_later_draws_their_fields_from_the_new_seeds():
    fleet = BatchedFleet("random_field", 3, random_field=FIELD)
    fleet.reset(seeds=0)  # draws through the typed generator list, which now exists
    fleet.step(np.zeros((3, 3, 6)))
    before = fleet.pose[[0, 2]].copy()
    fleet.reset(episodes=[1], seeds=[42])
    env = auv_env.parallel_env("random_field", random_field=FIELD)
    env.reset(seed=42)
    assert np.array_equal(fleet.pose[1], env.fleet_state().pose)
    assert np.array_equal(fleet.pose[[0, 2]], before)
    env.reset()  # and its next field continues the new seed's stream
    fleet.reset(episodes=[1])
    assert np.array_equal(fleet.pose[1], env.fleet_state().pose)


def test_perceived_states_are_every_episode_perceived_state_as_copies():
    fleet = BatchedFleet("multi_obstacle_disturbed", 3)
    fleet.reset(seeds=4)
    fleet.step(np.zeros((3, fleet.n_auvs, 6)))
    states = fleet.perceived_states()
    for e in range(3):
        one = fleet.perceived_state(e)
        for got, want in zip(states, one, strict=True):
            np.testing.assert_array_equal(np.asarray(got)[e], want)
    before = fleet.perceived_pose.copy()
    states.pose[:] = 0.0
    np.testing.assert_array_equal(fleet.perceived_pose, before)


# ---- the step as one compiled call (auv_env.env.step) ----------------------------------------------
def _composed_step(fleet, actions, draws):
    """What a step of ``fleet`` computes, by the generic calls and NumPy: the saturated wrench through
    ``rkmk4_step``, the current's step, the clock and obstacles, perception, ``observe``, the episode
    ends and ``rewards``."""
    from auv_env.dynamics import rkmk4_step, saturate
    from auv_env.env.core import MAX_ANGULAR_RATE, MAX_SPEED, observe, rewards

    scn, dist = fleet.scenario, fleet.scenario.disturbance
    clipped = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    wrench = saturate(clipped * fleet.action_scale, scn.vehicle)
    current = np.repeat(fleet.current[:, None, :], fleet.n_auvs, axis=1)
    pose, twist, finite = rkmk4_step(
        fleet.pose, fleet.twist, wrench, scn.vehicle, scn.physics_dt, current=current,
        substeps=scn.substeps, report_overflow=True,
    )  # fmt: skip
    blew_up = ~finite.all(axis=1)
    pose[blew_up], twist[blew_up] = fleet.pose[blew_up], fleet.twist[blew_up]
    dt = scn.control_dt
    new = FleetState(
        (np.round(fleet.t / dt) + 1) * dt, pose, twist, fleet.obstacle_center + dt * fleet.obstacle_velocity,
        fleet.obstacle_velocity, fleet.obstacle_radius, dist.next_current(fleet.current, dt, draws[:, :3]),
    )  # fmt: skip
    seen_pose, seen_twist = dist.perceive(new.pose, new.twist, draws[:, 3:].reshape(len(draws), -1, 9))
    seen = observe(
        fleet._ctx, new.pose, new.twist, new.obstacle_center, new.obstacle_velocity, new.obstacle_radius,
        seen_pose, seen_twist,
    )  # fmt: skip
    rate = np.linalg.norm(new.twist[..., :3], axis=-1)
    speed = np.linalg.norm(new.twist[..., 3:], axis=-1)
    diverged = ~(finite & (rate <= MAX_ANGULAR_RATE) & (speed <= MAX_SPEED)).all(axis=1)
    terminated = seen.collision.any(axis=1) | diverged
    steps = fleet.steps + 1
    steps_left = (fleet.max_cycles - steps).astype(np.float64)
    weights = fleet.settings.reward_weights
    reward, terms = rewards(seen, clipped, weights, terminated, steps_left, new.pose, new.twist, fleet.cruise)
    return new, seen, terminated, ~terminated & (steps >= fleet.max_cycles), diverged, reward, terms


@pytest.mark.parametrize("n_episodes", [3, 20], ids=["serial", "parallel"])
def test_a_step_is_advance_observe_endings_and_rewards_bit_for_bit(n_episodes):
    """The compiled step against the generic calls it stands for, with noise, a Gauss-Markov current,
    thrust limits and clipped actions, over steps where nothing restarts."""
    import copy

    fleet = BatchedFleet("multi_obstacle_disturbed", n_episodes, max_cycles=1000)
    fleet.reset(seeds=7)
    rng = np.random.default_rng(5)
    for _ in range(6):
        actions = rng.uniform(-1.5, 1.5, (n_episodes, 3, 6)).astype(np.float32)
        draws = np.stack([copy.deepcopy(g).standard_normal(3 + 27) for g in fleet._rngs])
        new, seen, terminated, truncated, diverged, reward, terms = _composed_step(fleet, actions, draws)
        result = fleet.step(actions)
        assert not result.final_obs  # nothing restarted: the whole batch is comparable
        for got, want in (
            (fleet.t, new.t),
            (fleet.pose, new.pose),
            (fleet.twist, new.twist),
            (fleet.obstacle_center, new.obstacle_center),
            (fleet.current, new.current),
            (result.obs, seen.obs),
            (result.errors, seen.errors),
            (result.clearance, seen.clearance),
            (result.collision, seen.collision),
            (result.terminated, terminated),
            (result.truncated, truncated),
            (result.diverged, diverged),
            (result.reward, reward),
            (result.terms, terms),
        ):
            assert got.tobytes() == np.asarray(want).tobytes()


def test_an_episode_that_blows_up_keeps_its_last_finite_state_and_ends_diverged():
    fleet = BatchedFleet("multi_obstacle", 3, action_scale=1e300)  # a unit action overflows RKMK4
    fleet.reset(seeds=0)
    fleet.step(np.zeros((3, 3, 6)))
    before = fleet.state(1)
    actions = np.zeros((3, 3, 6))
    actions[1, 2] = 1.0  # (the Coriolis products of 1e300 overflow)
    result = fleet.step(actions)
    assert result.terminated.tolist() == [False, True, False]
    final = result.final_perceived[1]
    assert np.array_equal(final.pose, before.pose) and np.array_equal(final.twist, before.twist)
    termination = REWARD_TERMS.index("reward_termination")
    assert np.isfinite(result.reward).all() and result.terms[1, 0, termination] < 0  # charged for lost steps
    assert np.isfinite(fleet.pose).all()
    assert np.array_equal(fleet.pose[0], fleet.pose[2])  # the others stepped on, alike


def test_a_state_made_non_finite_from_outside_is_refused_and_nothing_changes():
    fleet = BatchedFleet("multi_obstacle_disturbed", 2)
    fleet.reset(seeds=3)
    fleet.step(np.zeros((2, 3, 6)))
    fleet.twist[1, 0, 2] = np.nan  # the arrays are public
    snapshot = pickle.dumps(
        (fleet.pose, fleet.t, fleet.steps, fleet.current, fleet.perceived_pose, fleet.perceived_twist)
    )
    with pytest.raises(ValueError, match="not finite"):
        fleet.step(np.zeros((2, 3, 6)))
    after = (fleet.pose, fleet.t, fleet.steps, fleet.current, fleet.perceived_pose, fleet.perceived_twist)
    assert pickle.dumps(after) == snapshot


def test_one_non_finite_action_changes_nothing_in_any_episode():
    fleet = BatchedFleet("multi_obstacle_disturbed", 20)  # the parallel kernels
    fleet.reset(seeds=3)
    fleet.step(np.zeros((20, 3, 6)))
    state = (fleet.pose, fleet.twist, fleet.t, fleet.steps, fleet.current, fleet.perceived_pose)
    snapshot = pickle.dumps(state)
    generators = pickle.dumps([g.bit_generator.state for g in fleet._rngs])
    actions = np.zeros((20, 3, 6), np.float32)
    actions[13, 1, 4] = np.nan
    with pytest.raises(ValueError, match=r"episode\(s\) \[13\]"):
        fleet.step(actions)
    assert pickle.dumps(state) == snapshot
    assert pickle.dumps([g.bit_generator.state for g in fleet._rngs]) == generators  # nothing drawn


# ---- one step path: the options the views use -----------------------------------------------------
def _snapshot(fleet):
    arrays = (fleet.t, fleet.pose, fleet.twist, fleet.obstacle_center, fleet.current, fleet.steps)
    return pickle.dumps(([a.copy() for a in arrays], [g.bit_generator.state for g in fleet._rngs]))


def test_without_autoreset_an_ended_episode_waits_for_its_reset_and_nothing_moves():
    fleet = BatchedFleet("multi_obstacle", 2, autoreset=False, max_cycles=3)
    fleet.reset(seeds=[3, 4])
    for _ in range(3):
        result = fleet.step(np.zeros((2, 3, 6)))
    assert result.truncated.tolist() == [True, True] and sorted(result.final_obs) == [0, 1]
    assert fleet.steps.tolist() == [3, 3]  # they stay as they ended
    before = _snapshot(fleet)
    with pytest.raises(RuntimeError, match=r"episode\(s\) \[0, 1\] have ended"):
        fleet.step(np.zeros((2, 3, 6)))
    fleet.reset(episodes=[0])
    with pytest.raises(RuntimeError, match=r"episode\(s\) \[1\] have ended"):
        fleet.step(np.zeros((2, 3, 6)))
    assert fleet.steps.tolist() == [0, 3]
    fleet.reset(episodes=[1])
    fleet.step(np.zeros((2, 3, 6)))
    assert fleet.steps.tolist() == [1, 1] and before != _snapshot(fleet)


def _obstacle_ahead():
    """multi_obstacle with a sphere 2 m ahead of AUV 0's safety sphere, on its line of travel."""
    scn = auv_env.load_scenario("multi_obstacle")
    raw = copy.deepcopy(scn.raw)
    start, heading = scn.initial_pose[0, :3, 3], scn.initial_pose[0, :3, :3] @ scn.initial_twist[0, 3:]
    ahead = start + heading / np.linalg.norm(heading) * (1.0 + scn.controller.safety_radius + 2.0)
    raw["obstacle"][0] = {"center": ahead.tolist(), "radius": 1.0}
    return scenario_from_dict(raw)


def test_without_terminate_on_failure_a_collision_is_reported_and_the_episode_goes_on():
    scn = _obstacle_ahead()
    ending, going_on = (BatchedFleet(scn, 1, terminate_on_failure=flag) for flag in (True, False))
    for fleet in (ending, going_on):
        fleet.reset(seeds=0)
    for _ in range(30):
        a, b = (fleet.step(np.zeros((1, 3, 6))) for fleet in (ending, going_on))
        assert np.array_equal(a.collision, b.collision) and not b.terminated.any()
        if a.terminated[0]:
            break
    assert a.terminated[0] and b.collision[0, 0] and b.terms[0, 0, 2] < 0  # charged, not ended
    assert ending.steps[0] == 0 and going_on.steps[0] > 0  # the one restarted, the other flies on
    rollout = auv_env.simulate(scn, "zero", duration=10.0)  # simulate records the whole run
    assert len(rollout.t) == 101 and rollout_metrics(rollout)["collisions"] >= 1


def test_step_wrench_is_step_under_the_wrench_of_the_action():
    """Where the action is a wrench of the scale, both give the same state bit for bit; beyond the
    scale, the wrench is not clipped (only the vehicle's limits bind)."""
    normalised, wrenched = BatchedFleet("multi_obstacle", 2), BatchedFleet("multi_obstacle", 2)
    for fleet in (normalised, wrenched):
        fleet.reset(seeds=[1, 2])
    rng = np.random.default_rng(0)
    for _ in range(4):
        action = rng.uniform(-1, 1, (2, 3, 6))
        a, b = normalised.step(action), wrenched.step_wrench(action * normalised.action_scale)
        assert normalised.pose.tobytes() == wrenched.pose.tobytes()
        assert a.obs.tobytes() == b.obs.tobytes()
        np.testing.assert_allclose(a.reward, b.reward, rtol=1e-12)
    twice = BatchedFleet("multi_obstacle", 1)
    twice.reset(seeds=0)
    clipped = BatchedFleet("multi_obstacle", 1)
    clipped.reset(seeds=0)
    twice.step_wrench(2.0 * np.ones((1, 3, 6)) * twice.action_scale)
    clipped.step(2.0 * np.ones((1, 3, 6)))
    assert not np.array_equal(twice.twist, clipped.twist)


def test_settings_are_one_signature_and_bad_ones_are_typed_errors():
    with pytest.raises(TypeError, match=r"unknown setting\(s\) \['max_cycle'\]; the settings are \["):
        BatchedFleet("multi_obstacle", 1, max_cycle=5)
    with pytest.raises(TypeError, match="auv_formation_v3 got unknown setting"):
        auv_env.parallel_env("multi_obstacle", sensing=3.0)
    settings = EnvSettings.from_arguments("multi_obstacle", max_cycles=7)
    assert BatchedFleet(settings, 1).max_cycles == 7
    with pytest.raises(TypeError, match="beside an EnvSettings"):
        BatchedFleet(settings, 1, max_cycles=8)
    for flag in ("autoreset", "terminate_on_failure"):
        with pytest.raises(TypeError, match=flag):
            BatchedFleet("multi_obstacle", 1, **{flag: 1})


def test_reset_takes_ordered_seeds_or_generators_and_a_refusal_changes_nothing():
    fleet = BatchedFleet("multi_obstacle_disturbed", 2)
    fleet.reset(seeds=[5, 6])
    fleet.step(np.zeros((2, 3, 6)))
    before = _snapshot(fleet)
    for kwargs, error in (
        ({"seeds": {5, 6}}, TypeError),
        ({"generators": [np.random.default_rng(0)]}, ValueError),
        ({"generators": [0, 1]}, TypeError),
        ({"seeds": [1, 2], "generators": [np.random.default_rng(1), np.random.default_rng(2)]}, ValueError),
    ):
        with pytest.raises(error):
            fleet.reset(**kwargs)
        assert _snapshot(fleet) == before
    mine = [np.random.default_rng(9), np.random.default_rng(10)]
    seeded = BatchedFleet("multi_obstacle_disturbed", 2)
    fleet.reset(generators=mine)
    seeded.reset(seeds=[9, 10])  # gymnasium's seeding and numpy's default_rng: one stream per seed
    assert fleet._rngs[0] is mine[0]
    assert fleet.perceived_pose.tobytes() == seeded.perceived_pose.tobytes()


def test_the_env_is_a_view_of_its_batch(monkeypatch):
    """Every step of the ParallelEnv is one step of its one-episode batch, and what it reports is the
    batch's state; the scenario it shows is the one the batch drew."""
    from auv_env.env import batched

    env = auv_env.parallel_env("random_field_disturbed")
    calls = []
    step = batched.step_batch
    monkeypatch.setattr(batched, "step_batch", lambda *a: calls.append(1) or step(*a))
    env.reset(seed=3)
    for k in range(3):
        env.step({a: np.full(6, 0.2, dtype=np.float32) for a in env.agents})
        assert len(calls) == k + 1
    state, batch = env.fleet_state(), env.batch.state(0)
    assert all(np.array_equal(a, b) for a, b in zip(state, batch, strict=True))
    assert env.batch.n_episodes == 1 and not env.batch.autoreset
    drawn = env.batch.episode_scenario(0)
    assert np.array_equal(env.scenario.obstacles.centers, drawn.obstacles.centers)
    fresh = auv_env.load_scenario("random_field_disturbed", seed=3)  # the same draw by the registry
    assert np.array_equal(env.scenario.obstacles.centers, fresh.obstacles.centers)
    assert np.array_equal(env.scenario.initial_pose, fresh.initial_pose)


def test_a_refused_generator_or_draw_changes_nothing_the_caller_owns_either():
    env = auv_env.parallel_env("multi_obstacle")
    env.reset(seed=1)
    env.step({a: np.zeros(6) for a in env.agents})  # the compiled generator list exists now
    kept = env.np_random
    with pytest.raises(TypeError, match="numpy.random.Generator"):
        env.np_random = np.random.RandomState(0)
    assert env.np_random is kept and env.batch._generators()[0] is kept
    hard = {"n_obstacles": 5, "max_tries": 3, "corridor": 12.0, "radius_range": (2.0, 3.0)}
    fleet = BatchedFleet("random_field", 1, random_field=hard)
    mine = np.random.default_rng(3)
    state = mine.bit_generator.state
    with pytest.raises(ScenarioError):
        fleet.reset(generators=[mine])
    assert mine.bit_generator.state == state  # restored, as the batch's own are
    with pytest.raises(ValueError, match="2 generators for 1 episodes"):
        fleet.reset(generators=[mine, np.random.default_rng(4)])
    with pytest.raises(RuntimeError, match="before reset"):
        fleet.episode_scenario(0)
    with pytest.raises(IndexError):
        fleet.episode_scenario(-1)


def test_a_wrench_step_costs_at_most_what_a_normalised_step_can():
    """Charged on the applied (saturated) wrench over the scale, clipped as an action is: the bound
    that prices a terminated episode's remaining steps holds for wrench steps too."""
    fleet = BatchedFleet("multi_obstacle_disturbed", 1)
    fleet.reset(seeds=0)
    result = fleet.step_wrench(100.0 * np.ones((1, 3, 6)) * fleet.action_scale)
    assert np.allclose(result.terms[0, :, 3], -fleet.weights["control"])
