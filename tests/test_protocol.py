"""The residual study's protocol: failures charged, seeds kept apart, intervals that mean what they say,
and the study's files."""

import math
from pathlib import Path

import numpy as np
import pytest

from auv_env.metrics import FORMATION_TOLERANCE, charged_errors, episode_metrics, rms_formation_error

ROOT = Path(__file__).resolve().parent.parent


# ---- failures are charged ------------------------------------------------------------------------
def _episode(error, dt=0.1):
    t = dt * np.arange(len(error))
    force = np.full((len(error) - 1, 3, 3), 100.0)  # 100 N on every axis of 3 AUVs
    return t, np.asarray(error, dtype=float), force, np.full(len(error), 5.0)


def test_an_episode_that_ends_early_holds_its_last_error_to_the_horizon():
    t, error, force, clearance = _episode([1.0] * 150 + [0.2] * 51)  # ends at t = 20 s of 50
    m = episode_metrics(t, error, force, clearance, True, dt=0.1, horizon=50.0)
    assert m["failed"] == 1.0 and m["collisions"] == 1.0
    # the held samples: t = 10..50 s is 401 samples, 50 of them at 1.0, 351 at 0.2
    assert m["rms_formation_error"] == pytest.approx(math.sqrt((50 * 1.0 + 351 * 0.04) / 401))
    # dropping the missing 30 s instead would have reported a better error
    dropped = rms_formation_error(t, error)
    assert dropped > m["rms_formation_error"]  # (here: the early part was worse) ...
    t_full, e_full = charged_errors(t, error, 0.1, 50.0)
    assert len(t_full) == 501 and t_full[-1] == pytest.approx(50.0) and np.all(e_full[201:] == 0.2)
    # ... and an episode that ends while its error is large is charged that error for the rest
    t, error, force, clearance = _episode([0.01] * 150 + [3.0] * 51)
    charged = episode_metrics(t, error, force, clearance, True, dt=0.1, horizon=50.0)["rms_formation_error"]
    assert charged > rms_formation_error(t, error)  # the failure costs more than dropping would
    assert charged == pytest.approx(math.sqrt((50 * 1e-4 + 351 * 9.0) / 401))


def test_a_full_episode_is_not_charged_and_settling_uses_the_metrics_tolerance():
    error = np.concatenate([np.linspace(2.0, 0.0, 100), np.zeros(401)])
    t, error, force, clearance = _episode(error)
    m = episode_metrics(t, error, force, clearance, False, dt=0.1, horizon=50.0)
    assert m["failed"] == 0.0 and m["collisions"] == 0.0
    first_below = t[np.argmax(error < FORMATION_TOLERANCE)]
    assert m["time_to_formation"] == pytest.approx(first_below)
    # effort: the force's squared integral summed over AUVs and axes, in kN^2 s
    assert m["effort"] == pytest.approx(3 * 3 * 100.0**2 * 50.0 / 1e6)
    # an episode that never settles is charged the horizon, not left out as NaN
    t, error, force, clearance = _episode(np.full(501, 1.0))
    assert episode_metrics(t, error, force, clearance, False, 0.1, 50.0)["time_to_formation"] == 50.0


def test_the_evaluation_charges_a_colliding_episode():
    """Drifting (the zero policy) through random field 1 hits a sphere: the episode ends early, and its
    error is the charged one, equal to recomputing it from the error series held to the horizon."""
    import auv_env
    from training.contenders import load_contender
    from training.episodes import run_episode

    m = run_episode(load_contender("zero"), "random_field", 1)
    assert m["failed"] == 1.0 and m["collisions"] == 1.0
    env = auv_env.parallel_env("random_field")
    _, infos = env.reset(seed=1)
    t, error = [0.0], [infos["auv_0"]["formation_error"]]
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(6) for a in env.agents})
        t.append(infos["auv_0"]["t"])
        error.append(infos["auv_0"]["formation_error"])
    assert t[-1] < 49.0
    assert m["rms_formation_error"] == pytest.approx(
        rms_formation_error(*charged_errors(t, error, 0.1, 50.0))
    )


# ---- seeds kept apart ----------------------------------------------------------------------------
def test_no_training_run_draws_a_validation_or_test_episode():
    from training.protocol import TEST_SEEDS, TRAINING_SEEDS, VALIDATION_SEEDS, check_disjoint
    from training.train import load_config

    assert not set(VALIDATION_SEEDS) & set(TEST_SEEDS)
    assert len(TRAINING_SEEDS) >= 5
    configs = [
        load_config(ROOT / "training" / "configs" / f"{name}.toml", {"seed": seed})
        for name in ("plain", "residual", "residual_robust")
        for seed in TRAINING_SEEDS
    ]
    check_disjoint(configs)  # raises on an overlap
    bad = load_config(ROOT / "training" / "configs" / "residual.toml", {"seed": 7095})  # episodes 7095..7110
    with pytest.raises(ValueError, match="test seeds"):
        check_disjoint([bad])
    with pytest.raises(ValueError, match="overlap"):
        check_disjoint([], validation=[1, 2], test=[2, 3])


def test_a_training_episode_seed_draws_what_an_evaluation_reset_with_it_draws():
    """Why disjoint integers suffice: the batch's episode seeded s and reset(seed=s) draw one field."""
    import auv_env
    from auv_env.env.batched import BatchedFleet

    fleet = BatchedFleet("random_field", 2)
    fleet.reset(seeds=[41, 42])
    env = auv_env.parallel_env("random_field")
    env.reset(seed=42)
    assert np.array_equal(fleet.state(1).obstacle_center, env.fleet_state().obstacle_center)
    assert np.array_equal(fleet.state(1).pose, env.fleet_state().pose)


def test_held_out_layouts_lie_outside_every_training_range():
    from auv_env.world.random_field import FieldSampler
    from training.protocol import HELD_OUT_FIELD
    from training.train import load_config

    defaults = FieldSampler()
    for name in ("plain", "residual", "residual_robust", "residual_field"):
        config = load_config(ROOT / "training" / "configs" / f"{name}.toml")
        for part in [config, *config["mix"]]:
            field = {**dict(n_obstacles=defaults.n_obstacles), **part.get("random_field", {})}
            radius = field.get("radius_range", (defaults._args.radius_low, defaults._args.radius_high))
            speed = field.get("speed_range", (defaults._args.speed_low, defaults._args.speed_high))
            assert field["n_obstacles"] != HELD_OUT_FIELD["n_obstacles"]
            assert radius[1] < HELD_OUT_FIELD["radius_range"][0]
            assert speed[1] <= HELD_OUT_FIELD["speed_range"][0]


# ---- intervals -----------------------------------------------------------------------------------
def test_the_bootstrap_interval_of_the_iqm_matches_its_known_spread():
    """Uniform(0, 1) scores: the IQM is 0.5 and its standard error sqrt(winsorised variance /
    (0.25 n)) = sqrt(0.1667 / n); the 95% interval must contain 0.5 and be 2 x 1.96 of that wide."""
    from training.statistics import bootstrap_iqm

    rng = np.random.default_rng(1)
    n = 1000
    scores = rng.uniform(size=(n, 1))
    iqm, (low, high) = bootstrap_iqm(scores, reps=4000)
    assert low < 0.5 < high and low < iqm < high
    expected = 1.96 * math.sqrt(0.16667 / n)
    assert (high - low) / 2 == pytest.approx(expected, rel=0.15)
    assert bootstrap_iqm(scores, reps=4000) == (iqm, (low, high))  # seeded: reproducible
    assert bootstrap_iqm(np.full((10, 1), 3.0)) == (3.0, (3.0, 3.0))
    # the IQM ignores the worst quarter: one wild run moves it little, unlike the mean
    wild = scores.copy()
    wild[0] = 1e6
    assert abs(bootstrap_iqm(wild, reps=500)[0] - iqm) < 0.01


def test_a_performance_profile_counts_the_runs_at_or_below_each_threshold():
    from training.statistics import performance_profile

    ratios = np.array([[0.5], [1.0], [2.0], [4.0]])
    profile, (low, high) = performance_profile(ratios, taus=[0.25, 1.0, 3.0, 10.0], reps=500)
    assert np.allclose(profile, [0.0, 0.5, 0.75, 1.0])
    assert np.all(low <= profile) and np.all(profile <= high)


# ---- targets and the study's files ---------------------------------------------------------------
def _summary_row(scenario, group, contender, change, effort=1.0, collisions=(0,) * 5, seeds=5):
    return {
        "scenario": scenario, "group": group, "contender": contender, "training_seeds": seeds,
        "test_seeds": 4, "median_error_change": change, "median_effort_ratio": effort,
        "seeds_better": seeds if change < 0 else 0,
        "seed_collisions": list(collisions), "seed_failures": list(collisions),
        "reference_collisions": 0, "reference_failures": 0,
    }  # fmt: skip


def test_targets_are_judged_on_the_median_seed_and_the_stated_thresholds():
    from training.statistics import targets

    rows = [
        _summary_row("a", "disturbed", "residual_robust", -0.35),
        _summary_row("b", "disturbed", "residual_robust", -0.25),
        _summary_row("c", "disturbed", "residual_robust", -0.5, collisions=(0, 1, 1, 2, 0)),
        _summary_row("d", "undisturbed", "residual_robust", 0.02, effort=1.2),
        _summary_row("e", "noise floor", "residual_robust", -0.1),
        _summary_row("e", "noise floor", "filtered", -0.32, seeds=1),
    ]
    verdicts = {(v["scenario"], v["target"]): v["met"] for v in targets(rows)}
    assert verdicts[("a", "error at least 30% below the reference")]
    assert not verdicts[("b", "error at least 30% below the reference")]
    assert not verdicts[("c", "no more collisions")]  # the median seed collided once
    assert verdicts[("d", "error within +3% of the reference")] and not verdicts[("d", "effort within 1.1x")]
    assert verdicts[("e", "better of filtered and the residual at least 30% below the reference")]


def test_a_fleet_that_slows_down_misses_the_progress_target_and_old_studies_have_none():
    from training.protocol import SCENARIOS
    from training.statistics import analyse, targets

    test = next(s for s in SCENARIOS if s.group == "disturbed")

    def episode(contender, training_seed, seed, error, progress):
        return {
            "contender": contender, "training_seed": training_seed, "scenario": test.name, "test_seed": seed,
            "rms_formation_error": error, "effort": 1.0, "collisions": 0.0, "failed": 0.0,
            "min_clearance": 1.0, "time_to_formation": 5.0, "progress_ratio": progress,
        }  # fmt: skip

    def episodes(progress_kept):
        rows = [episode("reference", 0, k, 1.0, 0.8) for k in range(4)]
        rows += [episode("braked", t, k, 0.2, 0.8 * progress_kept) for t in range(5) for k in range(4)]
        return rows

    for kept, met in ((0.5, False), (0.97, True)):
        (row,) = [r for r in analyse(episodes(kept), [test]) if r["contender"] == "braked"]
        assert row["median_progress_kept"] == pytest.approx(kept)
        verdicts = {v["target"]: v["met"] for v in targets([row], "braked")}
        assert verdicts["error at least 30% below the reference"]  # the error alone would call it a win
        assert verdicts["keeps 95% of the reference's progress"] is met
    old = episodes(0.5)
    for r in old:
        r["progress_ratio"] = float("nan")  # a study run before progress was recorded
    (row,) = [r for r in analyse(old, [test]) if r["contender"] == "braked"]
    assert all("progress" not in v["target"] for v in targets([row], "braked"))


def test_the_course_change_is_the_angle_between_the_fleets_last_and_first_velocity():
    from training.contenders import load_contender
    from training.episodes import course_change, motion_metrics, run_episode

    assert course_change(np.array([1.0, 0, 0]), np.array([0, 2.0, 0])) == pytest.approx(90.0)
    assert course_change(np.array([1.0, 0, 0]), np.array([-1.0, 1e-9, 0])) == pytest.approx(180.0)
    assert course_change(np.array([1.0, 0, 0]), np.zeros(3)) == 0.0  # stopped: no course to compare
    dive = np.array([[0.6, 0, 0], [0.6, 0, -0.3], [0.6, 0, -0.6]])
    assert motion_metrics(dive, 0.1, 0.3)["course_change"] == pytest.approx(45.0)
    # the paper's law keeps the consensus velocity through every avoidance of its scenario
    episode = run_episode(load_contender("reference"), "multi_obstacle", 0, motion=True)
    assert episode["course_change"] < 0.1  # degrees (0.03 measured)


def test_a_fleet_turned_off_its_course_misses_the_course_target_and_old_studies_have_none():
    """Formation error is relative: a fleet that turns away from the obstacles flies a cheap formation on
    a mission it left. The course target compares the median seed's mean final course change with the
    reference's, with COURSE_SLACK (10 degrees) of room."""
    from training.protocol import COURSE_SLACK, SCENARIOS
    from training.statistics import analyse, targets

    test = next(s for s in SCENARIOS if s.group == "disturbed")

    def episode(contender, training_seed, seed, error, course):
        return {
            "contender": contender, "training_seed": training_seed, "scenario": test.name, "test_seed": seed,
            "rms_formation_error": error, "effort": 1.0, "collisions": 0.0, "failed": 0.0,
            "min_clearance": 1.0, "time_to_formation": 5.0, "progress_ratio": 0.8, "course_change": course,
        }  # fmt: skip

    def episodes(course):
        rows = [episode("reference", 0, k, 1.0, 12.0) for k in range(4)]
        rows += [episode("turned", t, k, 0.2, course + t) for t in range(5) for k in range(4)]
        return rows

    target = f"keeps the reference's course (within {COURSE_SLACK:g} degrees)"
    for course, met in ((40.0, False), (12.0 + COURSE_SLACK - 2.5, True), (0.0, True)):
        (row,) = [r for r in analyse(episodes(course), [test]) if r["contender"] == "turned"]
        assert row["median_course_excess"] == pytest.approx(course + 2.0 - 12.0)  # the median seed: t = 2
        verdicts = {v["target"]: v for v in targets([row], "turned")}
        assert verdicts["error at least 30% below the reference"]["met"]  # the error alone calls it a win
        assert verdicts[target]["met"] is met, verdicts[target]["numbers"]
    old = [{k: v for k, v in r.items() if k != "course_change"} for r in episodes(40.0)]  # before 0.15
    (row,) = [r for r in analyse(old, [test]) if r["contender"] == "turned"]
    assert all("course" not in v["target"] for v in targets([row], "turned"))


def test_a_tiny_study_writes_its_table_targets_and_figures_and_rereads_them(tmp_path):
    from training.protocol import SCENARIOS
    from training.study import CONTENDERS, run_study

    scenarios = [s for s in SCENARIOS if s.name in ("formation_disturbed", "held_out_field")]
    scripted = [c for c in CONTENDERS if c.directory is None]
    result = run_study(tmp_path, contenders=scripted, scenarios=scenarios, test_seeds=[7100, 7101],
                       learned="filtered", progress=False)  # fmt: skip
    for name in ("episodes.csv", "summary.csv", "table.md", "targets.md", "intervals.png", "profiles.png",
                 "seeds.png", "study.json"):  # fmt: skip
        assert (tmp_path / name).stat().st_size > 0, name
    rows = {(r["scenario"], r["contender"]): r for r in result["summary"]}
    assert rows[("formation_disturbed", "filtered")]["error_ratio"] < 1.0  # the filter helps on noise
    assert rows[("held_out_field", "filtered")]["error_ratio"] == 1.0  # and is exact without noise
    assert 0.3 < rows[("held_out_field", "reference")]["progress_ratio"] <= 1.05  # recorded per episode
    again = run_study(tmp_path / "again", scenarios=scenarios, episodes_csv=tmp_path / "episodes.csv",
                      learned="filtered", progress=False)  # fmt: skip
    assert (tmp_path / "again" / "table.md").read_text() == (tmp_path / "table.md").read_text()
    assert again["targets"] == result["targets"]


def test_a_study_of_one_test_seed_writes_every_figure(tmp_path):
    """One run per scenario has no bootstrap band: the profile is left out, not a crash after the
    tables (it was, in 0.11.0)."""
    from training.protocol import SCENARIOS
    from training.study import CONTENDERS, run_study

    scenarios = [s for s in SCENARIOS if s.name == "formation_disturbed"]
    scripted = [c for c in CONTENDERS if c.directory is None]
    run_study(tmp_path, contenders=scripted, scenarios=scenarios, test_seeds=[7100], learned="filtered",
              progress=False)  # fmt: skip
    for name in ("summary.csv", "table.md", "intervals.png", "profiles.png", "seeds.png"):
        assert (tmp_path / name).stat().st_size > 0, name


def test_the_fast_deterministic_actor_equals_sb3_predict():
    from training.contenders import deterministic_actor, load_contender

    for kind, path in (("residual", "residual_robust/seed0"), ("ppo", "plain_field/seed0")):
        model = load_contender(f"{kind}:{ROOT / 'training' / 'models' / path}").model
        x = np.random.default_rng(0).normal(size=(7,) + model.observation_space.shape).astype(np.float32) * 3
        assert np.array_equal(deterministic_actor(model)(x), model.predict(x, deterministic=True)[0])
