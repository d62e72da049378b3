"""One residual for every fleet (issue #27 part 4): the per-AUV residual on mixed fleets, mixed random
fields, the permutation-invariant extractor, training on several fleet sizes at once, and the fleet
study's statistics and targets."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

import auv_env
from auv_env.env.observation import ObservationLayout
from auv_env.world.random_field import random_field
from auv_env.world.registry import GENERATED
from auv_env.world.scenario import ScenarioError, load_scenario_file


# ---- the residual on a mixed fleet ---------------------------------------------------------------------
def test_an_acceleration_residual_uses_each_auvs_own_vehicle_on_a_mixed_fleet():
    from training.residual import ResidualAdapter, ResidualSpec

    scn = load_scenario_file("multi_obstacle_mixed_disturbed")
    env = auv_env.parallel_env("multi_obstacle_mixed_disturbed")
    adapter = ResidualAdapter(ResidualSpec(beta=0.2, units="acceleration"), scn, env.action_scales)
    r = np.linspace(-1, 1, 18).reshape(1, 3, 6)
    wrench = adapter.applied(np.zeros((1, 3, 6)), r)[0] * env.action_scales
    for i, model in enumerate(scn.controller_models):  # a 5 t vehicle and two 13.5 kg BlueROV2s
        accel = np.linalg.solve(model.generalised_inertia, wrench[i])
        np.testing.assert_allclose(accel, 0.2 * r[0, i], atol=1e-9)
    heavy, light = (m.generalised_inertia[3, 3] for m in scn.controller_models[:2])
    assert heavy > 100 * light
    base = np.full((1, 3, 6), 0.1)
    shown = adapter.frames(np.zeros((1, 3, 4)), base)[0, :, 4:]
    for i, model in enumerate(scn.controller_models):
        np.testing.assert_allclose(
            shown[i], model.generalised_inertia_inv @ (0.1 * env.action_scales[i]), rtol=1e-6
        )


def test_a_zero_residual_flies_the_reference_exactly_on_a_mixed_fleet():
    from training.residual import ResidualSpec, ResidualVecEnv

    venv = ResidualVecEnv("multi_obstacle_mixed", 1, spec=ResidualSpec(beta=0.3, units="acceleration"))
    venv.seed(3)
    venv.reset()
    poses = [venv.fleet.state(0).pose]
    for _ in range(199):
        venv.step(np.zeros((3, 6), np.float32))
        poses.append(venv.fleet.state(0).pose)
    reference = auv_env.simulate("multi_obstacle_mixed", seed=3, duration=20.0)
    assert np.abs(np.array(poses) - reference.pose[:200]).max() < 1e-9


# ---- mixed random fields ---------------------------------------------------------------------------------
def test_a_mixed_random_field_cycles_its_vehicles_by_slot():
    scn = random_field(1, n_auvs=5, vehicles=["vehicle", "bluerov2_heavy"], physics_dt=0.05)
    assert scn.vehicle_names == ("vehicle", "bluerov2_heavy", "vehicle", "bluerov2_heavy", "vehicle")
    assert scn.physics_dt == 0.05
    family = GENERATED["random_field_mixed_disturbed"]
    drawn = family.draw(np.random.default_rng(0), family.arguments({"n_auvs": 4}))
    assert drawn.vehicle_names == ("vehicle", "bluerov2_heavy", "vehicle", "bluerov2_heavy")
    assert drawn.disturbance.active and drawn.vehicles[0].max_force is not None  # the disturbed paper vehicle
    # the same draw with the family's own vehicle everywhere: only the vehicles differ
    same = random_field(1, n_auvs=5, vehicles=["vehicle"])
    assert same.vehicle_names == ("vehicle",) * 5


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"vehicles": ["vehicle", "bluerov2_heavy"]}, "physics_dt"),  # the BlueROV2 is too stiff at 0.1 s
        ({"vehicles": ["nope"]}, "unknown vehicle 'nope'"),
        ({"vehicles": []}, "non-empty list"),
        ({"vehicles": "bluerov2_heavy"}, "non-empty list"),
        ({"surge_sigma": -0.1}, "surge_sigma"),
        ({"start_spread": float("nan")}, "start_spread"),
    ],
)
def test_bad_mixed_field_arguments_are_refused_by_name(kwargs, match):
    with pytest.raises(ScenarioError, match=match):
        random_field(1, n_auvs=4, **kwargs)


def test_a_mixed_batch_draws_the_envs_fields_and_flies_every_vehicle():
    from auv_env.env.batched import BatchedFleet

    fleet = BatchedFleet("random_field_mixed", 2, random_field={"n_auvs": [3, 6]})
    fleet.reset(seeds=[11, 12])
    env = auv_env.parallel_env("random_field_mixed", random_field={"n_auvs": [3, 6]})
    env.reset(seed=11)
    assert np.array_equal(fleet.state(0).pose, env.fleet_state().pose)
    assert fleet.scenario.vehicle_names[:2] == ("vehicle", "bluerov2_heavy")
    np.testing.assert_array_equal(fleet.action_scales, env.action_scales)


# ---- the permutation-invariant extractor -------------------------------------------------------------------
def _extractor(history=2, ages=False, d=4, m=3):
    from training.set_extractor import FleetSetExtractor, set_extractor_kwargs

    layout = ObservationLayout(d, m, ages)
    kwargs = set_extractor_kwargs(layout, 7, history, None)
    space = spaces.Box(-np.inf, np.inf, (kwargs["frame_size"] * history,), np.float32)
    torch.manual_seed(0)
    return FleetSetExtractor(space, **kwargs, width=16), layout, kwargs["frame_size"]


def _frames(layout, frame_size, history, present_nb, present_ob, rng):
    x = rng.normal(size=(history, frame_size)).astype(np.float32)
    for t in range(history):
        for k in range(layout.n_neighbours):
            x[t, layout.neighbours_start + 13 * k + 12] = float(k < present_nb)
        for j in range(layout.n_obstacles):
            x[t, layout.obstacles_start + 5 * j + 4] = float(j < present_ob)
    return x


def test_the_extractor_is_invariant_to_the_order_of_neighbours_and_obstacles():
    extractor, layout, size = _extractor()
    rng = np.random.default_rng(0)
    x = _frames(layout, size, 2, 3, 2, rng)
    shuffled = x.copy()
    for t in range(2):
        nb = shuffled[t, 6 : 6 + 52].reshape(4, 13)
        shuffled[t, 6 : 6 + 52] = nb[[2, 0, 3, 1]].reshape(-1)
        ob = shuffled[t, layout.obstacles_start : layout.slot_error_start].reshape(3, 5)
        shuffled[t, layout.obstacles_start : layout.slot_error_start] = ob[[1, 2, 0]].reshape(-1)
    a, b = (extractor(torch.as_tensor(v.reshape(1, -1))) for v in (x, shuffled))
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    # but it does tell the frames apart: swapping the two frames' neighbours changes the features
    swapped = x.copy()
    swapped[0, 6:58], swapped[1, 6:58] = x[1, 6:58], x[0, 6:58]
    assert not torch.allclose(a, extractor(torch.as_tensor(swapped.reshape(1, -1))))


def test_absent_slots_do_not_reach_the_features_and_an_empty_set_pools_to_zero():
    extractor, layout, size = _extractor(history=1)
    rng = np.random.default_rng(1)
    x = _frames(layout, size, 1, 2, 0, rng)
    junk = x.copy()
    junk[0, 6 + 26 : 6 + 52] = 1e3  # slots 2 and 3 (absent) hold garbage ...
    junk[0, [6 + 26 + 12, 6 + 39 + 12]] = 0.0  # ... flagged absent
    junk[0, layout.obstacles_start : layout.slot_error_start] = 7.0  # every obstacle slot: garbage ...
    junk[0, layout.obstacles_start + 4 : layout.slot_error_start : 5] = 0.0  # ... flagged absent
    a, b = (extractor(torch.as_tensor(v.reshape(1, -1))) for v in (x, junk))
    torch.testing.assert_close(a, b)
    assert torch.count_nonzero(a[0, 48:]) == 0  # no obstacle: the obstacle pools (the last 2 x 16) are 0


def test_presence_thresholds_follow_the_normalisation_even_where_it_clips():
    from training.residual import ResidualSpec
    from training.set_extractor import set_extractor_kwargs

    layout = ObservationLayout(2, 1)
    size = layout.size + 7
    mean, std = np.zeros(size), np.ones(size)
    flag = layout.neighbours_start + 12
    mean[flag], std[flag] = 0.001, 0.03  # a flag set 0.1% of the time: its 1 is 33 sigma, clipped at 10
    spec = ResidualSpec(obs_mean=tuple(mean), obs_std=tuple(std))
    threshold = set_extractor_kwargs(layout, 7, 1, spec)["thresholds"][0]
    zero, one = (0 - 0.001) / 0.03, 10.0
    assert zero < threshold < one
    assert threshold == pytest.approx((zero + one) / 2)


def test_the_extractor_refuses_a_space_it_was_not_built_for():
    from training.set_extractor import FleetSetExtractor, set_extractor_kwargs

    kwargs = set_extractor_kwargs(ObservationLayout(4, 3), 7, 2, None)
    with pytest.raises(ValueError, match="2 frames"):
        FleetSetExtractor(spaces.Box(-1, 1, (kwargs["frame_size"],), np.float32), **kwargs)


# ---- training on several fleet sizes, flying any ---------------------------------------------------
def test_the_sets_extractor_needs_max_neighbours():
    from training.train import load_config, make_model, make_venv

    config = load_config(overrides={"n_episodes": 1, "policy": {"extractor": "sets"}, "calibrate": 0})
    with pytest.raises(ValueError, match="max_neighbours"):
        make_model(config, make_venv(config))


def test_one_model_trains_on_mixed_fleet_sizes_and_flies_an_unseen_size(tmp_path):
    from training.contenders import load_contender
    from training.episodes import run_episode
    from training.train import load_config, train

    config = load_config(overrides={
        "name": "fleet", "scenario": "random_field", "n_episodes": 1, "total_timesteps": 256,
        "random_field": {"n_auvs": [3, 5]}, "max_neighbours": 3, "units": "acceleration", "calibrate": 8,
        "mix": [{"scenario": "random_field_mixed", "n_episodes": 1, "random_field": {"n_auvs": 4}}],
        "ppo": {"n_steps": 32, "batch_size": 96, "n_epochs": 1}, "policy": {"extractor": "sets", "width": 8},
        "out": str(tmp_path), "checkpoint_every": 0,
    })  # fmt: skip
    model = train(config, progress=False)
    factory = load_contender(f"residual:{model}")
    assert factory.env_settings == {"max_neighbours": 3}
    metrics = run_episode(factory, "random_field", 7100, {"n_auvs": 7})  # never trained on 7
    assert np.isfinite(metrics["rms_formation_error"])


def test_a_mix_of_fleet_sizes_logs_one_step_summary():
    from training.mixed import StepSummary

    class Step:
        def __init__(self, e, n, hit):
            self.errors = np.zeros((e, 3))
            self.clearance = np.full((e, n), 2.0)
            self.collision = np.zeros((e, n), bool)
            self.collision[0, n - 1] = hit
            self.terminated = self.truncated = np.zeros(e, bool)

    summary = StepSummary([Step(2, 8, True), Step(3, 3, False)])
    assert summary.clearance.shape == (5, 8) and summary.collision.shape == (5, 8)
    assert np.isinf(summary.clearance[2:, 3:]).all() and summary.collision[0, 7]
    assert summary.collision.sum() == 1


# ---- the fleet study's statistics ------------------------------------------------------------------
def _rows(ratio, collided=0.0, effort=1.0, group="disturbed"):
    rows = []
    for contender, seeds, r, c, eff in (
        ("reference", 1, 1.0, 0.0, 1.0),
        ("residual_fleet", 5, ratio, collided, effort),
    ):
        for k in range(seeds):
            for s in range(10):
                rows.append({
                    "table": "sizes", "scenario": "random_field_disturbed", "group": group,
                    "vehicles": "homogeneous", "n_auvs": 5, "contender": contender, "training_seed": k,
                    "test_seed": 7100 + s, "rms_formation_error": 2.0 * r * (1 + 0.01 * s),
                    "effort": 100.0 * eff, "collisions": float(s == 0 and c > 0), "failed": 0.0,
                    "progress_ratio": 1.0,
                })  # fmt: skip
    return rows


@pytest.mark.parametrize(
    "ratio, collided, effort, group, met",
    [
        (0.5, 0.0, 1.0, "disturbed", True),
        (0.8, 0.0, 1.0, "disturbed", False),  # only 20% better
        (0.5, 1.0, 1.0, "disturbed", False),  # better, but it collides where the reference does not
        (0.5, 0.0, 1.2, "disturbed", False),  # better, but at more effort
        (1.02, 0.0, 1.05, "undisturbed", True),  # no harm
        (1.05, 0.0, 1.0, "undisturbed", False),  # 5% worse where the reference is right
    ],
)
def test_the_fleet_targets_judge_error_collisions_and_effort(ratio, collided, effort, group, met):
    from training.fleet_study import fleet_targets, summarise

    summary = summarise(_rows(ratio, collided, effort, group))
    (target,) = fleet_targets(summary)
    assert target["met"] is met
    learned = next(s for s in summary if s["contender"] == "residual_fleet")
    assert learned["median_ratio"] == pytest.approx(ratio) and learned["runs"] == 50


def test_a_mixed_random_field_of_drawn_sizes_passes_the_checkers():
    from pettingzoo.test import parallel_api_test

    kwargs = {"random_field": {"n_auvs": [3, 5]}, "max_neighbours": 3, "max_cycles": 20}
    parallel_api_test(auv_env.parallel_env("random_field_mixed", **kwargs), num_cycles=25)


def test_the_fleet_study_refuses_a_folder_without_shipped_models(tmp_path):
    from training.fleet_study import fleet_contenders

    with pytest.raises(ValueError, match="selection.json"):
        fleet_contenders(tmp_path)
    assert len(fleet_contenders()["residual_fleet"]) == 5  # the shipped seeds
