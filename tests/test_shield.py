"""The safety shield (``baselines/shield.py``): barrier conditions step by step on constructed
encounters, the infeasible case, the identity when nothing is near, the env option and the contender."""

from __future__ import annotations

import numpy as np
import pytest

import auv_env
from auv_env.env.batched import BatchedFleet
from auv_env.world.registry import load_scenario
from baselines.shield import INFEASIBLE, MODIFIED, UNTOUCHED, Shield, ShieldSettings

ENCOUNTER = """
name = "{name}"
duration = 40.0
control_dt = 0.1
physics_dt = 0.1
{vehicle}
[formation]
topology = "complete"
slots = [{{ position = [0.0, 0.0, 0.0] }}, {{ position = [0.0, 30.0, 0.0] }}]

[[auv]]
position = [0.0, 0.0, -5.0]
twist = [0.0, 0.0, 0.0, {speed}, 0.0, 0.0]

[[auv]]
position = {second}
twist = {second_twist}
{obstacle}
"""
SPHERE = "[[obstacle]]\ncenter = [15.0, 0.0, -5.0]\nradius = 2.0\n"


def _scenario(tmp_path, name, *, speed=1.0, second="[0.0, 30.0, -5.0]", second_twist="[0, 0, 0, 0, 0, 0]",
              obstacle=SPHERE, vehicle=""):  # fmt: skip
    path = tmp_path / f"{name}.toml"
    text = ENCOUNTER.format(name=name, speed=speed, second=second, second_twist=second_twist,
                            obstacle=obstacle, vehicle=vehicle)  # fmt: skip
    path.write_text(text)
    return str(path)


def _fly(scenario, steps, shield=True):
    """Zero actions (the proposal: coast straight on) under the shield; the true states per step."""
    fleet = BatchedFleet(scenario, 1, autoreset=False, terminate_on_failure=False, shield=shield)
    fleet.reset(seeds=0)
    poses, statuses = [fleet.pose.copy()], []
    for _ in range(steps):
        fleet.step(np.zeros((1, fleet.n_auvs, 6)))
        poses.append(fleet.pose.copy())
        statuses.append(fleet.shield_status.copy() if shield else None)
    return fleet, np.array(poses)[:, 0], statuses


def test_head_on_at_a_sphere_the_barrier_holds_at_every_step(tmp_path):
    scenario = _scenario(tmp_path, "head_on")
    fleet, poses, statuses = _fly(scenario, 300)
    r_s = fleet.scenario.controller.safety_radius
    clearance = np.linalg.norm(poses[:, 0, :3, 3] - [15.0, 0.0, -5.0], axis=1) - 2.0
    assert clearance.min() >= r_s  # h >= 0 at every step: the safety sphere never touches
    assert any(s[0, 0] == MODIFIED for s in statuses)  # it had to act
    _, unshielded, _ = _fly(scenario, 300, shield=False)
    free = np.linalg.norm(unshielded[:, 0, :3, 3] - [15.0, 0.0, -5.0], axis=1) - 2.0
    assert free.min() < r_s  # without it, the coasting AUV hits the sphere


def test_crossing_auvs_keep_their_safety_spheres_apart(tmp_path):
    # AUV 2 comes down the y axis at AUV 1's crossing point: a collision course without the shield
    scenario = _scenario(tmp_path, "crossing", speed=1.0, second="[15.0, 15.0, -5.0]",
                         second_twist="[0, 0, 0, 0.0, -1.0, 0]", obstacle="")  # fmt: skip
    fleet, poses, _ = _fly(scenario, 300)
    gap = (
        np.linalg.norm(poses[:, 0, :3, 3] - poses[:, 1, :3, 3], axis=1)
        - 2 * fleet.scenario.controller.safety_radius
    )
    assert gap.min() >= 0.0
    _, free, _ = _fly(scenario, 300, shield=False)
    assert (np.linalg.norm(free[:, 0, :3, 3] - free[:, 1, :3, 3], axis=1) - 0.6).min() < 0.0


def test_when_the_vehicle_cannot_brake_the_shield_says_so_and_stays_finite(tmp_path):
    weak = "[vehicle]\nmax_torque = [10.0, 10.0, 10.0]\nmax_force = [5.0, 5.0, 5.0]\n"
    scenario = _scenario(tmp_path, "weak", speed=2.0, vehicle=weak)
    fleet, poses, statuses = _fly(scenario, 200)
    status = np.array([s[0, 0] for s in statuses])
    assert (status == INFEASIBLE).any()  # documented: the barrier rows kept, the limits given up ...
    assert np.isfinite(poses).all()  # ... and the env's saturation clips the wrench: no NaN, no blow-up


def test_nothing_near_is_the_identity_bit_for_bit():
    scn = load_scenario("formation")
    shield = Shield(scn)
    rng = np.random.default_rng(0)
    pose = np.tile(np.eye(4), (4, 3, 1, 1))
    pose[..., :3, 3] = scn.formation.slots[:, :3, 3] * 3.0  # 30 m and more apart, beyond activation
    twist = rng.normal(0, 0.1, (4, 3, 6))
    wrench = rng.normal(0, 100.0, (4, 3, 6))
    out, status = shield(pose, twist, wrench, np.zeros((4, 0, 3)), np.zeros((4, 0, 3)), np.zeros((4, 0)))
    assert (status == UNTOUCHED).all()
    np.testing.assert_array_equal(out, wrench)


def test_the_shielded_batch_equals_the_shielded_parallel_env():
    scenario = "multi_obstacle_disturbed"
    env = auv_env.parallel_env(scenario, shield=True)
    obs, _ = env.reset(seed=3)
    batch = BatchedFleet(scenario, 1, autoreset=False, shield=True)
    batch.reset(seeds=3)
    rng = np.random.default_rng(1)
    for _ in range(60):
        action = rng.uniform(-1, 1, (3, 6))
        env.step({a: action[i] for i, a in enumerate(env.agents)})
        batch.step(action[None])
        np.testing.assert_array_equal(env.batch.pose, batch.pose)
        np.testing.assert_array_equal(env.batch.shield_status, batch.shield_status)


def test_bad_input_is_refused_and_changes_nothing():
    with pytest.raises(TypeError, match="shield"):
        BatchedFleet("formation", 1, shield="yes")
    with pytest.raises(ValueError, match="alpha_1"):
        Shield(load_scenario("formation"), ShieldSettings(alpha_1=0.0))
    with pytest.raises(ValueError, match="shield: expected"):
        two = (np.zeros((1, 2, 4, 4)), np.zeros((1, 2, 6)), np.zeros((1, 2, 6)))
        Shield(load_scenario("formation"))(*two, np.zeros((1, 0, 3)), np.zeros((1, 0, 3)), np.zeros((1, 0)))
    batch = BatchedFleet("multi_obstacle", 1, autoreset=False, shield=True)
    batch.reset(seeds=0)
    before = (batch.pose.copy(), batch.twist.copy(), batch.t.copy())
    with pytest.raises(ValueError):
        batch.step(np.full((1, 3, 6), np.nan))
    for a, b in zip(before, (batch.pose, batch.twist, batch.t), strict=True):
        np.testing.assert_array_equal(a, b)


def test_shielded_specs():
    from training.contender import SpecError, parse_spec

    spec = parse_spec("shielded:reference")
    assert spec.kind == "reference" and spec.shielded and str(spec) == "shielded:reference"
    assert parse_spec("shielded:residual:m.zip").path.name == "m.zip"
    for bad in ("shielded:", "shielded:shielded:reference", "shielded:oracle"):
        with pytest.raises(SpecError):
            parse_spec(bad)


def test_a_shielded_contender_runs_and_names_itself():
    from training.contenders import load_contender
    from training.episodes import run_episode

    factory = load_contender("shielded:reference")
    assert factory.name == "shielded:reference"
    row = run_episode(factory, "random_field_disturbed", 5001)
    assert row["collisions"] == 0 and np.isfinite(row["rms_formation_error"])


def test_the_qp_is_exact_between_nearly_parallel_active_rows():
    """Cyclic projections crawl between rows a few degrees apart (a head-on barrier and the surge
    limit); the exact finish gives the KKT point, checked against scipy's SLSQP."""
    from scipy.optimize import minimize

    from baselines.shield import _normalise_rows, _solve_qp

    angle = np.radians(5.0)
    G = np.array([[1.0, 0.0, 0.0], [np.cos(angle), np.sin(angle), 0.0], [0.0, 0.0, 5000.0]])
    b = np.array([1.0, 1.2, -1e9])  # the third: a far-off limit row in newtons' scale
    x0 = np.zeros(3)
    x, lam, trial, candidates = np.empty(3), np.empty(3), np.empty(3), np.zeros(9, dtype=np.int64)
    Gn, bn = G.copy(), b.copy()
    _normalise_rows(Gn, bn, 3)
    assert _solve_qp(Gn, bn, 3, x0, x, lam, trial, candidates, 200, 1e-9)
    rows = [{"type": "ineq", "fun": lambda y, q=q: G[q] @ y - b[q]} for q in range(3)]
    ref = minimize(lambda y: y @ y, np.array([2.0, 2.0, 0.0]), method="SLSQP", tol=1e-14, constraints=rows)
    np.testing.assert_allclose(x, ref.x, atol=1e-7)
    assert (G @ x >= b - 1e-9).all()
    # infeasible: two opposite half-planes with a gap between them
    Gi = np.array([[1.0, 0, 0], [-1.0, 0, 0]])
    bi = np.array([1.0, 0.0])  # x >= 1 and x <= 0
    assert not _solve_qp(Gi, bi, 2, x0, x, lam, trial, candidates, 200, 1e-9)


def test_the_qp_matches_slsqp_on_random_problems():
    from scipy.optimize import minimize

    from baselines.shield import _normalise_rows, _solve_qp

    rng = np.random.default_rng(7)
    x, lam, trial, candidates = np.empty(3), np.empty(8), np.empty(3), np.zeros(9, dtype=np.int64)
    checked = 0
    for _ in range(60):
        m = int(rng.integers(1, 7))
        G, b, x0 = (
            rng.normal(size=(m, 3)) * rng.uniform(0.1, 5e3, (m, 1)),
            rng.normal(size=m),
            rng.normal(size=3),
        )
        b *= np.linalg.norm(G, axis=1)
        Gn, bn = G.copy(), b.copy()
        _normalise_rows(Gn, bn, m)
        found = _solve_qp(Gn, bn, m, x0, x, lam, trial, candidates, 200, 1e-9)
        rows = [{"type": "ineq", "fun": lambda y, g=Gn[q], c=bn[q]: g @ y - c} for q in range(m)]
        ref = minimize(lambda y, p=x0: (y - p) @ (y - p), x0, method="SLSQP", tol=1e-13, constraints=rows)
        if ref.success and (Gn @ ref.x >= bn - 1e-7).all():
            assert found
            np.testing.assert_allclose(x, ref.x, atol=1e-5)
            checked += 1
    assert checked >= 40  # most random problems are feasible: the comparison ran


def test_the_shielded_residuals_configuration_is_chosen_on_collisions_then_progress_then_error(tmp_path):
    import json

    from training.shield_study import choose_configuration

    validation = {"scenarios": ["a", "b"], "seeds": [5100, 5101]}

    def sweep(name, runs, seeds=(0, 1, 2), finished=True, checked=validation):
        trials = [{"name": f"c0-seed{k}", "config": {"seed": k}} for k in seeds]
        (tmp_path / name).mkdir()
        (tmp_path / name / "sweep.json").write_text(json.dumps({"trials": trials, "validation": checked}))
        for trial, scenarios in zip(trials, runs, strict=False):
            (tmp_path / name / "trials" / trial["name"]).mkdir(parents=True)
            results = {
                s: {"collisions": c, "progress_kept": kept, "relative_rms_formation_error": err}
                for s, (c, kept, err) in scenarios.items()
            }
            if finished:
                path = tmp_path / name / "trials" / trial["name"] / "result.json"
                path.write_text(json.dumps({"validation": results}))
        return tmp_path / name

    fast_but_braking = sweep("braking", [{"a": (0, 0.6, 0.1), "b": (0, 1.0, 0.2)}] * 3)
    keeps_going = sweep("going", [{"a": (0, 0.99, 0.4), "b": (0, 1.2, 0.5)}] * 3)
    colliding = sweep("colliding", [{"a": (1, 1.0, 0.05), "b": (0, 1.0, 0.05)}] * 3)
    chosen, scores = choose_configuration([fast_but_braking, keeps_going, colliding])
    assert chosen["sweep"] == str(keeps_going)
    assert [s["progress_lost"] for s in scores] == [3, 0, 0] and scores[2]["collisions"] == 3
    other_seeds = sweep("seeds", [{"a": (0, 1.0, 0.1), "b": (0, 1.0, 0.1)}] * 2, seeds=(0, 1))
    other_episodes = sweep("episodes", [{"a": (0, 1.0, 0.1)}] * 3, checked={"scenarios": ["a"], "seeds": [1]})
    unfinished = sweep("unfinished", [{"a": (0, 1.0, 0.1)}] * 3, finished=False)
    for bad, match in ((other_seeds, "cannot be compared"), (other_episodes, "cannot be compared"),
                       (unfinished, "has not finished"), (tmp_path / "nothing", "not a sweep")):  # fmt: skip
        with pytest.raises(ValueError, match=match):
            choose_configuration([keeps_going, bad])


def test_the_shipped_shielded_residual_was_trained_shielded_on_v2s_reward_and_flies_shielded():
    pytest.importorskip("stable_baselines3")
    from pathlib import Path

    from training.contenders import load_contender
    from training.model_file import read_metadata

    models = sorted(
        (Path(__file__).resolve().parent.parent / "training/models/residual_shielded").glob("seed*.zip")
    )
    assert len(models) == 5  # the protocol's five training seeds
    for model in models:
        config = read_metadata(model)["config"]
        assert config["shield"] is True and config["progress_weight"] == 10.0
    factory = load_contender(f"shielded:residual:{models[0]}")
    assert factory.shielded and factory.name.startswith("shielded:")
