"""The potential-field baseline (``apf``), the traps, and the claims table built on them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auv_env.cli import main
from auv_env.sim import simulate
from auv_env.world.registry import builtin_scenarios, load_scenario
from baselines.point_agent import Disc, repulsive_force, simulate_point_agent
from baselines.potential_field import (
    APF_GAINS,
    PotentialFieldGains,
    PotentialFieldMemory,
    PotentialFieldPolicy,
    repulsion,
)
from training.claims import REACH_FRACTION
from training.episodes import motion_metrics

GAINS = PotentialFieldGains(eta=2.0, influence=3.0, goal_gain=0.5, min_distance=0.05, max_acceleration=1e6)


def _pose(*positions):
    pose = np.tile(np.eye(4), (1, len(positions), 1, 1))
    pose[0, :, :3, 3] = positions
    return pose


# ---- the law against a hand computation --------------------------------------------------------------
def test_repulsion_matches_khatibs_formula_by_hand():
    # AUV at the origin, sphere of radius 1 centred 2.3 m along +x: gap rho = 2.3 - 1 - 0.3 = 1.0 m
    push, nearest = repulsion(
        _pose([0.0, 0.0, 0.0]), np.array([[[2.3, 0, 0]]]), np.array([[1.0]]), 0.3, GAINS
    )
    magnitude = 2.0 * (1 / 1.0 - 1 / 3.0) / 1.0**2  # eta (1/rho - 1/rho_0) / rho^2 = 4/3
    np.testing.assert_allclose(push[0, 0], [-magnitude, 0, 0], rtol=1e-12)
    assert nearest[0, 0] == 0
    # diagonal, rho = 0.5 m: the push points from the centre to the AUV
    c = np.array([1.0, 1.0, 0.0]) / math.sqrt(2) * 1.8
    push, _ = repulsion(_pose([0.0, 0.0, 0.0]), c[None, None], np.array([[1.0]]), 0.3, GAINS)
    magnitude = 2.0 * (1 / 0.5 - 1 / 3.0) / 0.25
    np.testing.assert_allclose(push[0, 0], -c / 1.8 * magnitude, rtol=1e-12)


def test_repulsion_is_zero_beyond_the_influence_distance_and_floored_inside_it():
    far, nearest = repulsion(_pose([0.0, 0, 0]), np.array([[[4.31, 0, 0]]]), np.array([[1.0]]), 0.3, GAINS)
    np.testing.assert_array_equal(far, 0.0)  # rho = 3.01 > rho_0
    assert nearest[0, 0] == -1
    # rho below the floor: the gain is the floor's (finite), inside a collision too
    at_floor, _ = repulsion(_pose([0.0, 0, 0]), np.array([[[1.35, 0, 0]]]), np.array([[1.0]]), 0.3, GAINS)
    inside, _ = repulsion(_pose([0.0, 0, 0]), np.array([[[1.2, 0, 0]]]), np.array([[1.0]]), 0.3, GAINS)
    expected = 2.0 * (1 / 0.05 - 1 / 3.0) / 0.05**2
    np.testing.assert_allclose([at_floor[0, 0, 0], inside[0, 0, 0]], [-expected, -expected], rtol=1e-12)


def test_repulsion_between_auvs_and_its_cap():
    # two AUVs 1.6 m apart: gap 1.6 - 0.6 = 1.0 m, equal and opposite pushes
    push, _ = repulsion(_pose([0.0, 0, 0], [0, 1.6, 0]), np.zeros((1, 0, 3)), np.zeros((1, 0)), 0.3, GAINS)
    m = 2.0 * (1 / 1.0 - 1 / 3.0)
    np.testing.assert_allclose(push[0], [[0, -m, 0], [0, m, 0]], rtol=1e-12)
    capped = GAINS._replace(max_acceleration=0.5)
    push, _ = repulsion(_pose([0.0, 0, 0], [0, 1.6, 0]), np.zeros((1, 0, 3)), np.zeros((1, 0)), 0.3, capped)
    np.testing.assert_allclose(np.linalg.norm(push[0], axis=1), [0.5, 0.5], rtol=1e-12)


@pytest.mark.parametrize(
    "bad", [{"eta": 0.0}, {"influence": -1.0}, {"goal_gain": math.nan}, {"min_distance": 5.0}]
)
def test_invalid_gains_are_refused(bad):
    with pytest.raises(ValueError, match="apf"):
        PotentialFieldPolicy(load_scenario("multi_obstacle"), APF_GAINS._replace(**bad))


def test_the_batch_equals_one_episode_at_a_time_and_act_is_pure():
    scn = load_scenario("multi_obstacle")
    policy = PotentialFieldPolicy(scn)
    rollout = simulate("multi_obstacle", "reference", duration=3.0)
    from auv_env.world.state import FleetState

    states = [
        FleetState(
            float(rollout.t[s]), rollout.pose[s], rollout.twist[s], rollout.obstacle_center[s],
            np.zeros_like(rollout.obstacle_center[s]), rollout.obstacle_radius, np.zeros(3),
        )
        for s in (0, 20)
    ]  # fmt: skip
    memory = PotentialFieldMemory.initial(3)
    singles = [policy.act(s, memory) for s in states]
    batch = FleetState(*(np.stack([np.asarray(getattr(s, f)) for s in states]) for f in FleetState._fields))
    wrench, after = policy.act_batch(batch, PotentialFieldMemory.initial(3, 2))
    np.testing.assert_allclose(wrench, np.stack([w for w, _ in singles]), rtol=1e-12, atol=1e-12)
    assert after.started.all() and not memory.started  # the input memory is untouched
    restarted = after.restarted([1])
    assert restarted.started.tolist() == [True, False] and after.started.all()


def test_without_obstacles_the_fleet_keeps_the_reference_consensus_velocity():
    r = simulate("formation", "apf")
    v = np.einsum("nij,nj->ni", r.pose[-1, :, :3, :3], r.twist[-1, :, 3:])
    np.testing.assert_allclose(v, np.tile([2 / 3, 0, 0], (3, 1)), atol=1e-3)


# ---- the traps ---------------------------------------------------------------------------------------
def _centroid_velocity(rollout):
    return np.einsum("tnij,tnj->tni", rollout.pose[..., :3, :3], rollout.twist[..., 3:]).mean(axis=1)


@pytest.mark.parametrize("trap", ["trap_sphere", "trap_concave", "trap_crossing"])
def test_the_potential_field_is_held_in_the_trap_while_the_reference_passes(trap):
    """The issue's stall: speed below 5% of cruise for > 10 s, or never getting there. The potential
    field's fleet is held in front of the obstacle (or sent back and forth by it) to the end: its
    leader never gets past the obstacle and the fleet covers under the claims' ``REACH_FRACTION`` of
    the cruise distance.
    The reference's fleet gets past, every AUV of it, at a speed that never drops that low for long."""
    obstacles = load_scenario(trap).obstacles
    far_side = (obstacles.centers[:, 0] + obstacles.radii).max()
    apf = simulate(trap, "apf")
    held = motion_metrics(_centroid_velocity(apf), 0.1, 60.0)
    assert apf.pose[:, 0, 0, 3].max() < far_side  # the leader never gets past
    assert held["stalled"] == 1 or held["progress_ratio"] < REACH_FRACTION
    ref = simulate(trap, "reference")
    passed = motion_metrics(_centroid_velocity(ref), 0.1, 60.0)
    assert passed["stalled"] == 0 and passed["progress_ratio"] > 0.9
    assert ref.pose[-1, : 2 if trap == "trap_crossing" else 1, 0, 3].min() > far_side  # the avoiders are past
    from auv_env.metrics import rollout_metrics

    assert rollout_metrics(apf)["collisions"] == 0
    if trap != "trap_concave":  # the reference hits the U's wall: the claims table says so
        assert rollout_metrics(ref)["collisions"] == 0


def test_the_traps_are_registered_and_built_as_described():
    names = builtin_scenarios()
    assert {"trap_sphere", "trap_concave", "trap_graze", "trap_crossing"} <= set(names)
    r_s = load_scenario("trap_sphere").controller.safety_radius
    sphere = load_scenario("trap_sphere")
    assert sphere.obstacles.centers[0, 1] == 0.0 and sphere.obstacles.centers[0, 2] == -5.0  # on the line
    wall = load_scenario("trap_concave").obstacles
    d = np.linalg.norm(wall.centers[:, None] - wall.centers[None], axis=-1) - wall.radii[:, None] - wall.radii
    np.fill_diagonal(d, np.inf)
    assert d.min(axis=1).max() < 2 * r_s  # no AUV fits between neighbouring spheres
    graze = load_scenario("trap_graze").obstacles
    assert np.isclose(abs(graze.centers[0, 1] - (-10.0)) - graze.radii[0], 0.5)  # 0.5 m from AUV 2's line
    crossing = load_scenario("trap_crossing").obstacles
    for y in (0.0, 6.0):  # AUVs 1 and 2 both fly into the sphere
        assert abs(crossing.centers[0, 1] - y) < crossing.radii[0]


def test_scenarios_lists_the_traps(capsys):
    assert main(["scenarios"]) == 0
    out = capsys.readouterr().out
    assert all(t in out for t in ("trap_sphere", "trap_concave", "trap_graze", "trap_crossing"))


# ---- motion metrics ----------------------------------------------------------------------------------
def test_a_stall_is_more_than_ten_seconds_below_five_percent_of_cruise():
    cruise = np.array([[2 / 3, 0, 0]])
    slow = np.array([[0.04 * 2 / 3, 0, 0]])
    exactly = np.concatenate([cruise, np.repeat(slow, 100, 0), np.repeat(cruise, 50, 0)])
    assert motion_metrics(exactly, 0.1, 15.1)["stalled"] == 0  # 10.0 s is not more than 10 s
    longer = np.concatenate([cruise, np.repeat(slow, 101, 0), np.repeat(cruise, 50, 0)])
    m = motion_metrics(longer, 0.1, 15.2)
    assert m["stalled"] == 1 and math.isclose(m["slow_time"], 10.1)
    backwards = np.concatenate([cruise, np.repeat(-cruise, 20, 0)])
    assert motion_metrics(backwards, 0.1, 2.1)["stalled"] == 1  # ends behind its start
    at_rest = {"progress": 0.0, "progress_ratio": 1.0, "slow_time": 0.0, "stalled": 0, "course_change": 0.0}
    assert motion_metrics(np.zeros((5, 3)), 0.1, 0.5) == at_rest


def test_progress_is_charged_to_the_horizon():
    cruising = np.tile([[2 / 3, 0, 0]], (101, 1))  # 10 s flown, then the episode ended
    m = motion_metrics(cruising, 0.1, 50.0)
    assert math.isclose(m["progress"], 20 / 3) and math.isclose(m["progress_ratio"], 0.2)


# ---- the point agent ---------------------------------------------------------------------------------
def test_point_agent_repulsion_by_hand_and_the_distance_correction():
    disc = Disc((5.0, 0.0), 1.0)
    f = repulsive_force([3.5, 0.0], [10.0, 0.0], disc, eta=1.0, influence=1.5)  # rho = 0.5
    np.testing.assert_allclose(f, [-(1 / 0.5 - 1 / 1.5) / 0.25, 0.0], rtol=1e-12)
    np.testing.assert_array_equal(repulsive_force([2.0, 0.0], [10.0, 0.0], disc, 1.0, 1.5), 0.0)
    # corrected: -grad(U_rep |q - q_T|^2) = khatib |q - q_T|^2 - 2 U_rep (q - q_T)
    u = 0.5 * (1 / 0.5 - 1 / 1.5) ** 2
    g = repulsive_force([3.5, 0.0], [10.0, 0.0], disc, 1.0, 1.5, corrected=True)
    np.testing.assert_allclose(g, f * 6.5**2 - 2 * u * np.array([-6.5, 0.0]), rtol=1e-12)

    # against a numerical gradient of the corrected potential
    def potential(q):
        rho = disc.clearance(np.asarray(q))
        return 0.5 * (1 / rho - 1 / 1.5) ** 2 * np.sum((np.asarray(q) - [10.0, 0.0]) ** 2)

    q, h = np.array([3.6, 0.3]), 1e-6
    numeric = -np.array([(potential(q + h * e) - potential(q - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(repulsive_force(q, [10.0, 0.0], disc, 1.0, 1.5, True), numeric, rtol=1e-5)


def test_point_agent_local_minimum_and_goal_inaccessibility():
    disc = Disc((5.0, 0.0), 1.0)
    way = {
        law: simulate_point_agent([0.0, 0.0], [0.0, 0.0], [10.0, 0.0], disc, avoidance=law, duration=40.0)
        for law in ("gyroscopic", "potential", "corrected")
    }
    assert np.linalg.norm(way["gyroscopic"].q[-1] - [10.0, 0.0]) < 1e-3
    for law in ("potential", "corrected"):  # stuck in front of the disc, at rest, untouched
        assert way[law].q[-1, 0] < 4.0 and np.linalg.norm(way[law].q_dot[-1]) < 1e-3
        assert way[law].clearance.min() > 0.0
    beside = {
        law: simulate_point_agent([0.0, 0.5], [0.0, 0.0], [5.0, 1.3], disc, avoidance=law, duration=40.0)
        for law in ("potential", "corrected")
    }
    assert np.linalg.norm(beside["potential"].q[-1] - [5.0, 1.3]) > 0.3  # repelled off its target
    assert np.linalg.norm(beside["corrected"].q[-1] - [5.0, 1.3]) < 1e-2


def test_point_agent_refuses_an_unknown_law():
    with pytest.raises(ValueError, match="avoidance"):
        simulate_point_agent([0, 0], [0, 0], [1, 0], Disc((5.0, 0.0), 1.0), avoidance="magnetic")


# ---- the contender, the claims ----------------------------------------------------------------------
def test_apf_is_a_contender_and_a_simulate_policy(tmp_path, capsys):
    from training.contender import parse_spec
    from training.episodes import run_episodes

    assert parse_spec("apf").kind == "apf"
    (row,) = run_episodes([("apf", "trap_sphere", 0)], progress=False, motion=True)
    assert row["progress_ratio"] < 0.5 and row["collisions"] == 0
    assert (
        main(["simulate", "trap_sphere", "--policy", "apf", "--out", str(tmp_path), "--duration", "5"]) == 0
    )


def test_verdicts_follow_fishers_test():
    from training.claims import verdict

    def row(success, runs=20, deterministic=False):
        return {"success": success, "runs": runs, "deterministic": deterministic}

    assert verdict(row(20), row(5)) == "wins"
    assert verdict(row(5), row(20)) == "loses"
    assert verdict(row(12), row(10)) == "ties"  # two successes in 20 is noise
    assert verdict(row(1, 1, True), row(0, 1, True)) == "wins"  # an exact trap: one deterministic run each
    assert verdict(row(1, 1), row(0, 1)) == "ties"  # one noisy run each decides nothing


@pytest.mark.slow
def test_claims_runs_end_to_end_on_a_small_budget(tmp_path):
    from training.claims import run_claims

    result = run_claims(
        tmp_path,
        seeds=(7200,),
        contenders=("reference", "apf"),
        densities=(0,),
        max_density=0,
        progress=False,
    )
    names = {p.name for p in tmp_path.iterdir()}
    assert {"episodes.csv", "table.md", "verdicts.md", "traps.png", "density.png", "point_agent.png"} <= names
    by = {(r["scenario"], r["contender"]): r for r in result["summary"]}
    assert by[("trap_sphere", "apf")]["success"] == 0 and by[("trap_sphere", "apf")]["reached"] == 0
    assert by[("trap_sphere", "reference")]["success"] == 1
    verdicts = (tmp_path / "verdicts.md").read_text()
    assert "| trap_sphere | 1/1 | 0/1 | wins |" in verdicts
    # the tables and figures again from episodes.csv alone, without an episode: the same verdicts
    (tmp_path / "verdicts.md").unlink()
    again = run_claims(tmp_path, seeds=(7200,), episodes_csv=tmp_path / "episodes.csv", progress=False)
    assert (tmp_path / "verdicts.md").read_text() == verdicts
    assert len(again["rows"]) == len(result["rows"])


def test_claims_cli_refuses_bad_seeds(capsys):
    assert main(["claims", "--seeds", "0", "--out", "/nonexistent/x"]) != 0
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.slow
def test_claims_resume_the_groups_a_stopped_run_finished(tmp_path, monkeypatch):
    from training import claims

    calls = []
    real = claims._run

    def counting(jobs, *args):
        calls.append({j["scenario"] for j in jobs})
        if any(j["density"] == 5 for j in jobs):
            raise KeyboardInterrupt  # stopped in the second density
        return real(jobs, *args)

    monkeypatch.setattr(claims, "_run", counting)
    small = {"seeds": (7200,), "contenders": ("reference", "apf"), "densities": (0, 5), "max_density": 5}
    with pytest.raises(KeyboardInterrupt):
        claims.run_claims(tmp_path, progress=False, **small)
    assert (tmp_path / "claims.partial.jsonl").is_file() and not (tmp_path / "table.md").exists()
    calls.clear()
    monkeypatch.setattr(claims, "_run", real)
    result = claims.run_claims(tmp_path, progress=False, **small)
    assert {r["density"] for r in result["rows"]} == {None, 0, 5}
    assert not (tmp_path / "claims.partial.jsonl").exists()


def test_the_density_sweep_ends_where_the_sampler_cannot_place_the_spheres(tmp_path):
    from training import claims

    limit = claims._undrawable(500, (7200,))
    assert limit["density"] == 500 and "could not place" in limit["error"]
    assert claims._undrawable(5, (7200, 7201)) is None
