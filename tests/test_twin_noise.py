"""The reference controller under the disturbed scenarios: twins that retire, limits, a pure law."""

import numpy as np
import pytest

import auv_env
from auv_env.metrics import rollout_metrics
from auv_env.world.state import initial_state
from baselines import ConsensusGyroPolicy, ControllerMemory

DISTURBED_OBSTACLES = ["multi_obstacle_disturbed", "moving_obstacle_disturbed"]


class Recorder:
    """Wraps the policy for ``simulate`` and records twin births and retirements, with the reason."""

    name = "consensus_gyro"

    def __init__(self, scenario):
        self.policy = ConsensusGyroPolicy(scenario)
        self.scenario = scenario
        self.born, self.retired = [], []

    @property
    def diagnostics(self):
        return self.policy.diagnostics

    def reset(self, state=None):
        self.policy.reset(state)

    def __call__(self, state):
        before = self.policy.memory
        wrench = self.policy(state)
        after = self.policy.memory
        timeout = self.scenario.controller.twin_timeout
        for i in np.flatnonzero(~before.twin_active & after.twin_active):
            self.born.append((state.t, int(i)))
        for i in np.flatnonzero(before.twin_active & ~after.twin_active):
            by_timeout = before.twin_clear_time[i] + self.scenario.control_dt >= timeout - 1e-9
            self.retired.append((state.t, int(i), "timeout" if by_timeout else "tolerance"))
        return wrench


def run(name, seed):
    scn = auv_env.load_scenario(name)
    rec = Recorder(scn)
    rollout = auv_env.simulate(scn, rec, seed=seed)
    return rec, rollout


@pytest.mark.parametrize("name", DISTURBED_OBSTACLES)
def test_every_twin_retires_under_noise_by_the_tolerance_rule(name):
    for seed in range(8):
        rec, rollout = run(name, seed)
        assert rec.born, (name, seed, "no twin: the fleet missed the obstacles")
        assert len(rec.retired) == len(rec.born), (seed, rec.born, rec.retired)
        assert all(reason == "tolerance" for *_, reason in rec.retired), rec.retired  # not the fallback
        assert not rollout.twin_active[-1].any()


def test_a_twin_created_on_the_range_edge_does_not_retire_at_once():
    # with noise the range test flickers at its edge; the dwell keeps one twin per encounter
    rec, _ = run("multi_obstacle_disturbed", 0)
    lifetimes = [t1 - t0 for (t0, _), (t1, _, _) in zip(sorted(rec.born), sorted(rec.retired), strict=True)]
    assert min(lifetimes) >= auv_env.load_scenario("multi_obstacle_disturbed").controller.twin_dwell


def test_noise_aware_tolerances_and_the_undisturbed_ones():
    quiet = ConsensusGyroPolicy(auv_env.load_scenario("multi_obstacle"))
    assert quiet.twin_tolerances == (1e-3, 1e-3)
    noisy = ConsensusGyroPolicy(auv_env.load_scenario("multi_obstacle_disturbed"))
    d = noisy.scenario.disturbance
    assert noisy.twin_tolerances[0] == pytest.approx(1e-3 + 3 * np.sqrt(3) * d.position_noise)
    rms = np.sqrt(3 * (d.velocity_noise**2 + d.angular_rate_noise**2))
    assert noisy.twin_tolerances[1] == pytest.approx(1e-3 + 3 * rms)


def test_a_twin_that_never_converges_retires_at_the_timeout():
    scn = auv_env.load_scenario("multi_obstacle", ["controller.twin_timeout=2.0"])
    policy = ConsensusGyroPolicy(scn)
    state = initial_state(scn)
    memory = ControllerMemory.initial(scn.n_auvs)
    far = memory.twin_pose.copy()
    far[0, :3, 3] = state.pose[0, :3, 3] + [5.0, 0.0, 0.0]  # a twin 5 m away: far outside any tolerance
    memory = memory._replace(twin_active=np.array([True, False, False]), twin_pose=far)
    alive = []
    for _ in range(30):
        _, memory = policy.act(state, memory)  # the AUV stays put, clear of every obstacle
        alive.append(bool(memory.twin_active[0]))
    assert alive.index(False) == 19  # retired at the 20th step clear: 2.0 s of 0.1 s steps


def test_the_twin_flies_under_the_vehicle_limits():
    scn = auv_env.load_scenario("multi_obstacle_disturbed")
    policy = ConsensusGyroPolicy(scn)
    state = initial_state(scn)
    memory = ControllerMemory.initial(scn.n_auvs)
    far = memory.twin_pose.copy()
    far[0] = state.pose[0]
    far[0, :3, 3] += [-40.0, 0.0, 0.0]  # far behind its slot: the law asks for a huge surge force
    memory = memory._replace(twin_active=np.array([True, False, False]), twin_pose=far)
    _, after = policy.act(state._replace(obstacle_center=state.obstacle_center + 100.0), memory)
    dv = np.abs(after.twin_twist[0, 3:] - memory.twin_twist[0, 3:])
    model = scn.controller_model
    limit = scn.vehicle.max_force / np.diag(model.mass) * scn.control_dt
    assert dv[0] == pytest.approx(limit[0], rel=1e-3)  # saturated surge
    assert (dv <= limit * (1 + 1e-9)).all()


def test_act_is_pure_and_peek_does_not_advance():
    scn = auv_env.load_scenario("multi_obstacle")
    policy = ConsensusGyroPolicy(scn)
    rollout = auv_env.simulate(scn, policy, duration=20.0)  # leaves a twin alive mid-avoidance
    assert policy.memory.twin_active.any()
    state = initial_state(scn)._replace(
        t=float(rollout.t[-1]),
        pose=rollout.pose[-1],
        twist=rollout.twist[-1],
        obstacle_center=rollout.obstacle_center[-1],
    )
    memory = policy.memory
    copies = [a.copy() for a in memory]
    first = policy.peek(state)
    second, nxt = policy.act(state, memory)
    np.testing.assert_array_equal(first, second)
    for a, b in zip(memory, copies, strict=True):
        np.testing.assert_array_equal(a, b)  # act changed nothing it was given
    assert policy.memory is memory  # peek left the policy's memory as it was
    np.testing.assert_array_equal(policy(state), first)  # calling acts the same, then advances
    for a, b in zip(policy.memory, nxt, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(policy.memory.twin_pose, memory.twin_pose)


def test_the_undisturbed_reproduction_is_untouched_by_the_noise_rules():
    # without noise the tolerances are the paper's 1e-3 and neither dwell nor timeout ever binds
    for name in ("multi_obstacle", "moving_obstacle"):
        base = rollout_metrics(auv_env.simulate(name))
        ruled_out = rollout_metrics(
            auv_env.simulate(name, overrides=["controller.twin_dwell=0.0", "controller.twin_timeout=1000.0"])
        )
        assert base == ruled_out
