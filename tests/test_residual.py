"""Disturbances, the residual wrapper, training end to end, and the evaluation's determinism."""

import numpy as np
import pytest

import auv_env
from auv_env.world.disturbance import Disturbance
from auv_env.world.scenario import ScenarioError, load_scenario_file


# ---- disturbances ------------------------------------------------------------------------------------
def test_disturbed_variants_exist_and_the_paper_scenarios_stay_undisturbed():
    for name in ("formation", "multi_obstacle", "moving_obstacle"):
        assert not load_scenario_file(name).disturbance.active
        d = load_scenario_file(name + "_disturbed")
        assert d.disturbance.active and d.vehicle.max_force is not None and d.vehicle.damping_quadratic.any()


def test_constant_current_carries_a_drifting_fleet():
    # heavy damping (time constant M / D = 11 s) so that the water's pull shows within 60 s
    heavy = ["vehicle.damping=[500.0, 500.0, 500.0, 500.0, 500.0, 500.0]"]
    scn = load_scenario_file("formation", [*heavy, "disturbance.current=[0.0, 0.3, 0.0]"])
    drift = auv_env.simulate(scn, policy="none", duration=60.0)
    v = np.einsum("nij,nj->ni", drift.pose[-1, :, :3, :3], drift.twist[-1, :, 3:])
    assert np.allclose(v, [0.0, 0.3, 0.0], atol=0.01)  # drifting AUVs end up moving with the water
    still = auv_env.simulate(load_scenario_file("formation", heavy), policy="none", duration=60.0)
    assert np.abs(np.einsum("nij,nj->ni", still.pose[-1, :, :3, :3], still.twist[-1, :, 3:])).max() < 0.01


def test_gauss_markov_current_has_its_stationary_spread_and_is_seeded():
    d = Disturbance(current=np.array([0.1, 0.0, 0.0]), current_sigma=0.05, current_tau=5.0)
    rng = np.random.default_rng(0)
    c = np.tile(d.current, (4000, 1))
    samples = []
    for _ in range(400):
        c = d.next_current(c, 0.1, rng.standard_normal(c.shape))
        samples.append(c[:, 0])
    samples = np.array(samples)
    assert abs(samples[-1].std() - 0.05) < 0.005 and abs(samples[-1].mean() - 0.1) < 0.005
    lag = np.corrcoef(samples[-1], samples[-11])[0, 1]  # 1 s apart: exp(-1/5)
    assert abs(lag - np.exp(-0.2)) < 0.05
    scn = load_scenario_file("multi_obstacle_disturbed")
    a, b = auv_env.simulate(scn, seed=3, duration=5.0), auv_env.simulate(scn, seed=3, duration=5.0)
    assert np.array_equal(a.pose, b.pose)
    assert not np.array_equal(a.pose, auv_env.simulate(scn, seed=4, duration=5.0).pose)


def test_sensing_noise_reaches_the_observation_not_the_truth():
    env = auv_env.parallel_env("formation_disturbed")
    env.reset(seed=0)
    true, seen = env.fleet_state(), env.perceived_state()
    assert not np.array_equal(true.pose, seen.pose)
    assert np.abs(true.pose[:, :3, 3] - seen.pose[:, :3, 3]).max() < 6 * 0.05
    assert np.array_equal(true.pose[:, :3, :3], seen.pose[:, :3, :3])


def test_model_error_and_no_quadratic_damping_in_the_controllers_model():
    scn = load_scenario_file("multi_obstacle_disturbed")
    model = scn.controller_model
    assert np.allclose(model.mass, 1.15 * scn.vehicle.mass) and np.allclose(
        model.damping, 0.5 * scn.vehicle.damping
    )
    assert not model.damping_quadratic.any() and scn.vehicle.damping_quadratic.any()


@pytest.mark.parametrize(
    "override, key",
    [
        ("disturbance.wind=1.0", "disturbance.wind"),
        ("disturbance.current=[1.0, 2.0]", "disturbance.current"),
        ("disturbance.current_tau=0.0", "disturbance.current_tau"),
        ("disturbance.position_noise=-1.0", "disturbance.position_noise"),
        ("disturbance.model_mass_error=-2.0", "disturbance.model_mass_error"),
    ],
)
def test_invalid_disturbances_name_the_key(override, key):
    with pytest.raises(ScenarioError, match=key):
        load_scenario_file("multi_obstacle", [override])


# ---- the residual wrapper ------------------------------------------------------------------------------
@pytest.mark.parametrize("scenario", ["multi_obstacle", "multi_obstacle_disturbed"])
def test_zero_residual_flies_the_reference_policy_exactly(scenario):
    from training.residual import ResidualVecEnv

    venv = ResidualVecEnv(scenario, 2)
    venv.seed(7)
    obs = venv.reset()
    assert obs.shape == (6, venv.fleet.layout.size + 6)
    poses = [venv.fleet.state(0).pose]
    while len(poses) < 501:
        obs, _, dones, _ = venv.step(np.zeros((6, 6), np.float32))
        if dones[0]:
            break
        poses.append(venv.fleet.state(0).pose)
    reference = auv_env.simulate(scenario, seed=7)
    assert len(poses) == 500  # the last step truncates and restarts the episode
    assert np.abs(np.array(poses) - reference.pose[:500]).max() < 1e-9


def test_the_terminal_observation_carries_the_base_action_of_the_final_state():
    from baselines import ConsensusGyroPolicy
    from training.residual import ResidualVecEnv

    venv = ResidualVecEnv("multi_obstacle_disturbed", 1, max_cycles=5)
    venv.seed(3)
    obs = venv.reset()
    mirror = ConsensusGyroPolicy(venv.fleet.scenario)  # the reference, fed what the wrapper's is fed
    scale = venv.fleet.action_scale
    base = np.clip(mirror(venv.fleet.perceived_state(0)) / scale, -1, 1)
    np.testing.assert_array_equal(obs[:, -6:], base.astype(np.float32))
    for _ in range(5):
        previous = base
        obs, _, dones, infos = venv.step(np.zeros((3, 6), np.float32))
        if dones[0]:
            break
        base = np.clip(mirror(venv.fleet.perceived_state(0)) / scale, -1, 1)
        np.testing.assert_array_equal(obs[:, -6:], base.astype(np.float32))
    assert dones.all() and all(i["TimeLimit.truncated"] for i in infos)
    final = venv.inner.last_step.final_perceived[0]
    assert final.t == pytest.approx(0.5)  # the final state, not the restarted one
    expected = np.clip(mirror.peek(final) / scale, -1, 1).astype(np.float32)
    for i, info in enumerate(infos):
        np.testing.assert_array_equal(info["terminal_observation"][-6:], expected[i])
    assert not np.array_equal(expected, previous.astype(np.float32))  # v0 carried the previous step's
    # the restarted episode's base comes from a reset controller on the new first state
    fresh = ConsensusGyroPolicy(venv.fleet.scenario)
    np.testing.assert_array_equal(
        obs[:, -6:], np.clip(fresh(venv.fleet.perceived_state(0)) / scale, -1, 1).astype(np.float32)
    )


def test_applied_action_is_the_clipped_sum_and_plain_has_no_base():
    from auv_env.env.batched import BatchedFleet
    from training.residual import ResidualVecEnv

    venv = ResidualVecEnv("multi_obstacle", 1, beta=0.5)
    venv.seed(2)
    venv.reset()
    base = venv._base.copy()
    residual = np.linspace(-1, 1, 18).reshape(3, 6).astype(np.float32)
    venv.step(residual)
    manual = BatchedFleet("multi_obstacle", 1)
    manual.reset(seeds=2)
    manual.step(np.clip(base + 0.5 * residual, -1, 1))
    assert np.array_equal(venv.fleet.pose, manual.pose)
    plain = ResidualVecEnv("multi_obstacle", 1, plain=True)
    assert plain.observation_space.shape[0] == plain.fleet.layout.size
    with pytest.raises(ValueError, match="beta"):
        ResidualVecEnv("multi_obstacle", 1, beta=0.0)
    with pytest.raises(ValueError, match="shape"):
        venv.step_async(np.zeros((2, 6)))


# ---- training and evaluation end to end --------------------------------------------------------------
def test_tiny_training_run_saves_a_model_that_loads_and_starts_at_the_reference(tmp_path):
    from stable_baselines3 import PPO

    from training.train import load_config, make_model, make_venv, train

    config = load_config(
        overrides={
            "scenario": "multi_obstacle_disturbed",
            "n_episodes": 2,
            "total_timesteps": 2048,
            "out": str(tmp_path),
            "checkpoint_every": 1024,
            "ppo": {"n_steps": 64, "batch_size": 128},
        }
    )
    fresh = make_model(config, make_venv(config))
    obs = fresh.get_env().reset()
    assert np.array_equal(fresh.predict(obs, deterministic=True)[0], np.zeros((6, 6)))  # starts at the base
    path = train(config, progress=False)
    assert path.exists() and path.stat().st_size < 1_000_000
    assert list((tmp_path / "checkpoints").glob("*.zip"))
    assert list((tmp_path / "tensorboard").rglob("events.out.tfevents.*"))
    model = PPO.load(path, device="cpu")
    again = PPO.load(path, device="cpu")
    assert np.array_equal(
        model.predict(obs, deterministic=True)[0], again.predict(obs, deterministic=True)[0]
    )
    with pytest.raises(ValueError, match="unknown training key"):
        load_config(overrides={"epochs": 3})


def test_evaluation_is_deterministic_and_writes_its_table(tmp_path):
    from training.evaluate import evaluate, write_table

    a = evaluate(["reference", "zero"], ["formation_disturbed"], [0, 1], progress=False)
    b = evaluate(["reference", "zero"], ["formation_disturbed"], [0, 1], progress=False)
    for ra, rb in zip(a, b, strict=True):  # equal, NaN included (no obstacles: no clearance)
        assert ra.keys() == rb.keys()
        assert all(ra[k] == rb[k] or (ra[k] != ra[k] and rb[k] != rb[k]) for k in ra)
    ref, zero = a
    assert ref["failed"] == 0.0 and ref["rms_formation_error"] < zero["rms_formation_error"]
    written = write_table(a, tmp_path)
    assert all(p.exists() for p in written)
    assert "formation_disturbed" in (tmp_path / "evaluation.md").read_text()
    with pytest.raises(ValueError, match="unknown policy"):
        evaluate(["magic"], ["formation"], [0], progress=False)


def test_the_shipped_models_load_are_small_and_evaluate_deterministically():
    from pathlib import Path

    from training.contenders import load_contender
    from training.episodes import run_episode

    models = Path(__file__).resolve().parent.parent / "training" / "models"
    for name in ("residual", "residual_robust", "plain_field"):
        shipped = sorted((models / name).glob("seed*.zip"))
        assert len(shipped) == 5 and all(p.stat().st_size < 1_000_000 for p in shipped)
    # the .zip suffix is optional
    residual = load_contender(f"residual:{models / 'residual_robust' / 'seed0'}")
    assert residual.beta == 0.3 and residual.kind == "residual" and residual.spec.gate == "obstacles"
    a = run_episode(residual, "moving_obstacle_disturbed", 1000)
    b = run_episode(residual, "moving_obstacle_disturbed", 1000)
    assert a == b and a["collisions"] == 0.0  # deterministic
    reference = run_episode(load_contender("reference"), "moving_obstacle_disturbed", 1000)
    assert a["rms_formation_error"] != reference["rms_formation_error"]  # the residual acts
    plain = load_contender(f"ppo:{models / 'plain_field' / 'seed0.zip'}")
    assert plain.kind == "ppo" and run_episode(plain, "moving_obstacle_disturbed", 1000) != a


# ---- the residual's spec: base, units, history, gate, normalisation ----------------------------------
def test_a_zero_residual_on_the_filtered_base_flies_the_filtered_reference():
    from baselines import ConsensusGyroPolicy
    from baselines.state_filter import FilteredPolicy, KalmanStateFilter
    from training.residual import ResidualSpec, ResidualVecEnv

    spec = ResidualSpec(base="filtered", history=3, filter_noise=(0.3, 2e-5))
    venv = ResidualVecEnv("formation_disturbed", 1, spec=spec)
    venv.seed(4)
    obs = venv.reset()
    scn = venv.fleet.scenario
    noise = {"acceleration_noise": 0.3, "angular_acceleration_noise": 2e-5}  # the spec's, not the defaults
    mirror = FilteredPolicy(ConsensusGyroPolicy(scn), KalmanStateFilter.for_scenario(scn, **noise))
    scale = venv.fleet.action_scale
    frame = venv.fleet.layout.size + 6
    assert obs.shape == (3, 3 * frame)
    for step in range(20):
        base = np.clip(mirror(venv.fleet.perceived_state(0)) / scale, -1, 1)
        np.testing.assert_allclose(obs[:, frame - 6 : frame], base.astype(np.float32), atol=1e-6)
        if step == 0:  # the first frame fills the history
            assert np.array_equal(obs[:, :frame], obs[:, frame : 2 * frame])
        newest = obs[:, :frame].copy()
        obs, _, _, _ = venv.step(np.zeros((3, 6), np.float32))
        assert np.array_equal(obs[:, frame : 2 * frame], newest)  # the history shifts by one frame


def test_an_acceleration_residual_is_the_same_physical_correction_on_any_vehicle():
    from training.residual import ResidualAdapter, ResidualSpec

    spec = ResidualSpec(beta=0.2, units="acceleration")
    r = np.linspace(-1, 1, 18).reshape(3, 6)
    for name in ("multi_obstacle", "multi_obstacle_disturbed"):  # unlimited (30 m/s^2 scale) and limited
        scn = load_scenario_file(name)
        env = auv_env.parallel_env(name)
        adapter = ResidualAdapter(spec, scn, env.action_scale)
        wrench = (adapter.applied(np.zeros((3, 6)), r) - 0.0) * env.action_scale
        accel = wrench @ np.linalg.inv(scn.controller_model.generalised_inertia).T
        np.testing.assert_allclose(accel, 0.2 * r, atol=1e-9)  # beta r in rad/s^2 and m/s^2, clipped never
        base = np.full((3, 6), 0.1)
        shown = adapter.frames(np.zeros((3, 4)), base)[:, 4:]  # the base as the acceleration it asks for
        np.testing.assert_allclose(
            shown, (base * env.action_scale) @ scn.controller_model.generalised_inertia_inv.T, rtol=1e-6
        )


def test_the_obstacle_gate_leaves_open_water_to_the_base_exactly():
    from training.residual import ResidualSpec, ResidualVecEnv

    spec = ResidualSpec(gate="obstacles")
    with_gate = ResidualVecEnv("formation_disturbed", 1, spec=spec)  # no obstacles anywhere
    without = ResidualVecEnv("formation_disturbed", 1)
    for v in (with_gate, without):
        v.seed(5)
        v.reset()
    loud = np.full((3, 6), 0.9, np.float32)
    for _ in range(10):
        a, _, _, _ = with_gate.step(loud)
        b, _, _, _ = without.step(np.zeros((3, 6), np.float32))
    assert np.array_equal(with_gate.fleet.pose, without.fleet.pose)
    assert np.all(a[:, -1] == 0.0)  # the gate, shown to the policy
    near = ResidualVecEnv("moving_obstacle", 1, spec=spec)  # its sphere is sensed from 5.4 s to 45 s
    near.seed(0)
    near.reset()
    gates = []
    for _ in range(499):
        near.step(np.zeros((3, 6), np.float32))
        gates.append(near._gate[0].copy())
    gates = np.array(gates)
    assert gates.any() and not gates.all() and np.all(gates == gates[:, :1])  # the fleet gates as one


def _random_rotations(rng, shape):
    from scipy.spatial.transform import Rotation

    return Rotation.random(int(np.prod(shape)), random_state=rng).as_matrix().reshape(shape + (3, 3))


@pytest.mark.parametrize("units", ["acceleration", "normalised"])
def test_a_neutral_residual_applies_no_torque_and_moves_force_only_between_the_consensus_members(units):
    from training.residual import ResidualAdapter, ResidualSpec

    rng = np.random.default_rng(4)
    scn = load_scenario_file("multi_obstacle_disturbed")  # thrust limits: the normalised scales differ
    scale = auv_env.parallel_env("multi_obstacle_disturbed").action_scale
    beta = 0.02 if units == "acceleration" else 0.2  # no clip at the limits: that would keep a net force
    free = ResidualAdapter(ResidualSpec(beta=beta, units=units), scn, scale)
    neutral = ResidualAdapter(ResidualSpec(beta=beta, units=units, neutral=True), scn, scale)
    r = rng.uniform(-1, 1, (3, 3, 6))
    rotations = _random_rotations(rng, (3, 3))
    twins = np.array([[False, False, False], [True, False, False], [True, True, True]])
    base = np.zeros((3, 3, 6))
    wrench = neutral.applied(base, r, None, (rotations, twins)) * scale
    assert np.abs(wrench / scale).max() < 1
    free_wrench = free.applied(base, r, None, (rotations, twins)) * scale
    assert np.all(wrench[..., :3] == 0.0)  # no torque
    force = np.einsum("enij,enj->eni", rotations, wrench[..., 3:])  # inertial, N
    free_force = np.einsum("enij,enj->eni", rotations, free_wrench[..., 3:])
    np.testing.assert_allclose(force[twins], free_force[twins], atol=1e-9)  # an avoiding AUV's, as it was
    for e in range(3):
        members = ~twins[e]
        if members.any():  # what the members take sums to zero: their free forces less their mean
            np.testing.assert_allclose(force[e, members].sum(axis=0), 0.0, atol=1e-9)
            mean = free_force[e, members].mean(axis=0)
            np.testing.assert_allclose(force[e, members], free_force[e, members] - mean, atol=1e-9)
    assert np.abs(free_force[0].sum(axis=0)).max() > 10  # N: there was a net force to remove
    with pytest.raises(ValueError, match="attitudes and twins"):
        neutral.applied(base, r)
    with pytest.raises(ValueError, match="shapes"):
        neutral.applied(base, r, None, (rotations[:, :2], twins))
    with pytest.raises(ValueError, match="plain"):
        ResidualSpec(neutral=True, plain=True)
    with pytest.raises(ValueError, match="neutral"):
        ResidualSpec(neutral=1)


def _course(env) -> np.ndarray:
    """The fleet's mean inertial velocity ``(3,)`` of a one-episode residual env."""
    f = env.fleet
    return np.einsum("enij,enj->eni", f.pose[..., :3, :3], f.twist[..., 3:]).mean(axis=1)[0]


def test_a_neutral_residual_keeps_the_consensus_velocity_in_open_water():
    """A loud random residual (an Ornstein-Uhlenbeck process, often saturated) for 200 steps of the
    paper's formation: the fleet's mean velocity stays what the paper's law keeps, its initial one, when
    the residual is neutral; a free one turns the fleet."""
    from training.residual import ResidualSpec, ResidualVecEnv

    def course_change(neutral: bool) -> float:
        env = ResidualVecEnv(
            "formation", 1, spec=ResidualSpec(beta=0.3, units="acceleration", neutral=neutral)
        )
        env.seed(0)
        env.reset()
        start = _course(env)
        rng, r = np.random.default_rng(0), np.zeros((3, 6))
        for _ in range(200):
            r = 0.95 * r + 0.3 * rng.normal(size=(3, 6))
            env.step(np.clip(r, -1, 1).astype(np.float32))
        return float(np.linalg.norm(_course(env) - start) / np.linalg.norm(start))

    assert course_change(False) > 0.1
    # zero net force is zero mean acceleration to the added mass's anisotropy (its axes differ by 5e-5)
    assert course_change(True) < 1e-4


def test_calibration_normalises_frames_and_is_stored_with_the_model(tmp_path):
    from training.checkpoint import read_metadata
    from training.contenders import load_contender
    from training.residual import ResidualSpec
    from training.train import load_config, make_venv, train

    overrides = {
        "scenario": "random_field_disturbed", "n_episodes": 2, "total_timesteps": 512, "out": str(tmp_path),
        "checkpoint_every": 0, "calibrate": 20, "history": 2, "units": "acceleration", "base": "filtered",
        "gate": "obstacles", "ppo": {"n_steps": 64, "batch_size": 192},
        "mix": [{"scenario": "random_field", "n_episodes": 1}],
    }  # fmt: skip
    config = load_config(overrides=overrides)
    venv = make_venv(config)
    spec = venv.venv.residual_spec
    assert spec.obs_mean is not None and len(spec.obs_std) == venv.observation_space.shape[0] // 2
    frames = venv.reset()[:, : len(spec.obs_std)]
    assert np.abs(frames).max() <= 10.0
    path = train(config, progress=False)
    meta = read_metadata(path)
    stored = ResidualSpec.from_metadata(meta)
    assert stored == spec  # the same measured normalisation, the same settings
    assert meta["train_seconds"] > 0 and meta["timesteps_per_second"] > 0
    policy = load_contender(f"residual:{path}")
    assert policy.spec == spec
    bad_values = [
        (dict(units="newtons"), "units"),
        (dict(history=0), "history"),
        (dict(gate="x"), "gate"),
        (dict(neutral="yes"), "neutral"),
        (dict(mix=[{"n_episodes": 2}]), "mix"),
        (dict(residual_weight=-1), "residual_weight"),
    ]
    for bad, match in bad_values:
        with pytest.raises(ValueError, match=match):
            load_config(overrides={**overrides, **bad})


def test_mixed_parts_must_agree_on_the_observation():
    from training.mixed import MixedVecEnv
    from training.residual import ResidualVecEnv

    with pytest.raises(ValueError, match="observes"):
        MixedVecEnv(
            [ResidualVecEnv("multi_obstacle", 1), ResidualVecEnv("formation", 1, n_obstacle_observations=1)]
        )


def test_critic_warmup_fits_the_critic_only_and_layer_norm_models_reload(tmp_path):
    import torch
    from stable_baselines3 import PPO

    from training.train import load_config, make_model, make_venv, warm_up_critic

    config = load_config(
        overrides={
            "scenario": "multi_obstacle_disturbed",
            "n_episodes": 2,
            "total_timesteps": 4096,
            "out": str(tmp_path),
            "ppo": {"n_steps": 64, "batch_size": 128, "n_epochs": 2},
            "policy": {"net_arch": [16, 16], "log_std_init": -2.5, "layer_norm": True},
        }
    )
    model = make_model(config, make_venv(config))
    assert any(isinstance(m, torch.nn.LayerNorm) for m in model.policy.mlp_extractor.policy_net)
    actor = [p.detach().clone() for p in model.policy.mlp_extractor.policy_net.parameters()]
    critic = [p.detach().clone() for p in model.policy.value_net.parameters()]
    warm_up_critic(model, 1024)
    assert model.num_timesteps >= 1024
    assert all(
        torch.equal(a, b)
        for a, b in zip(actor, model.policy.mlp_extractor.policy_net.parameters(), strict=True)
    )
    assert not model.policy.action_net.weight.any()  # still the base policy
    assert not all(
        torch.equal(a, b) for a, b in zip(critic, model.policy.value_net.parameters(), strict=True)
    )
    model.save(tmp_path / "ln.zip")
    again = PPO.load(tmp_path / "ln.zip", device="cpu")
    x = np.random.default_rng(0).normal(size=(4,) + model.observation_space.shape).astype(np.float32)
    assert np.array_equal(again.predict(x, deterministic=True)[0], model.predict(x, deterministic=True)[0])
