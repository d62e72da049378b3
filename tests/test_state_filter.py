"""The Kalman state filter on synthetic signals, and the filtered reference policy."""

import numpy as np
import pytest

from auv_env import lie
from baselines.state_filter import FilteredPolicy, FilterMemory, KalmanStateFilter


def _track(steps=600, dt=0.1, seed=0):
    """One AUV moving at 0.5 m/s along a slowly turning circle (rate 0.02 rad/s about z, plus a slow
    pitch oscillation): true poses and body twists, and their noisy measurements."""
    rng = np.random.default_rng(seed)
    t = dt * np.arange(steps)
    rates = np.stack([np.zeros(steps), 0.01 * np.sin(0.1 * t), np.full(steps, 0.02)], axis=1)
    pose = np.zeros((steps, 4, 4))
    pose[0] = np.eye(4)
    for k in range(1, steps):  # integrate the body twist exactly over each step
        xi = np.concatenate([rates[k - 1], [0.5, 0.0, 0.0]])
        pose[k] = pose[k - 1] @ lie.se3_exp(dt * xi)
    twist = np.concatenate([rates, np.tile([0.5, 0.0, 0.0], (steps, 1))], axis=1)
    noise = (0.05, 0.02, 0.005)
    seen_pose = pose.copy()
    seen_pose[:, :3, 3] += noise[0] * rng.standard_normal((steps, 3))
    seen_twist = twist.copy()
    seen_twist[:, :3] += noise[2] * rng.standard_normal((steps, 3))
    seen_twist[:, 3:] += noise[1] * rng.standard_normal((steps, 3))
    return pose, twist, seen_pose, seen_twist, noise


def _run(f, seen_pose, seen_twist):
    memory = FilterMemory.initial(())
    out_pose, out_twist = [], []
    for p, w in zip(seen_pose, seen_twist, strict=True):
        fp, fw, memory = f.step(p, w, memory)
        out_pose.append(fp)
        out_twist.append(fw)
    return np.array(out_pose), np.array(out_twist)


def test_the_filter_cuts_the_noise_of_a_moving_turning_vehicle():
    pose, twist, seen_pose, seen_twist, (p_sd, v_sd, w_sd) = _track()
    f = KalmanStateFilter(0.1, p_sd, v_sd, w_sd)
    fp, fw = _run(f, seen_pose, seen_twist)
    late = slice(100, None)  # after the filter has settled

    def rms(a):
        return float(np.sqrt(np.mean(a[late] ** 2)))

    raw_x, raw_w = rms(seen_pose[:, :3, 3] - pose[:, :3, 3]), rms(seen_twist[:, :3] - twist[:, :3])
    est_x, est_w = rms(fp[:, :3, 3] - pose[:, :3, 3]), rms(fw[:, :3] - twist[:, :3])
    est_v = rms(fw[:, 3:] - twist[:, 3:])
    assert est_x < raw_x / 3  # position: fused with the velocity
    assert est_w < raw_w / 3  # rate: the exact attitudes show it
    assert est_v < rms(seen_twist[:, 3:] - twist[:, 3:])
    # no lag-bias on a steady turn: the mean rate error is small against the noise
    assert abs(np.mean(fw[late, 2] - twist[late, 2])) < 0.2 * w_sd
    assert np.array_equal(fp[:, :3, :3], seen_pose[:, :3, :3])  # the attitude is passed as measured


def test_the_filter_starts_on_its_first_measurement_and_runs_over_batches():
    pose, twist, seen_pose, seen_twist, noise = _track(steps=30)
    f = KalmanStateFilter(0.1, *noise)
    p0, w0, _ = f.step(seen_pose[0], seen_twist[0], FilterMemory.initial(()))
    assert np.allclose(p0, seen_pose[0]) and np.allclose(w0, seen_twist[0])
    one = _run(f, seen_pose, seen_twist)
    # the same two signals as a batch (2, 1) give the same estimates, row by row
    memory = FilterMemory.initial((2, 1))
    for k in range(30):
        bp, bw, memory = f.step(
            np.stack([seen_pose[k][None]] * 2), np.stack([seen_twist[k][None]] * 2), memory
        )
    assert np.allclose(bp[1, 0], one[0][-1]) and np.allclose(bw[0, 0], one[1][-1])
    restarted = memory.restarted([1])
    assert restarted.started.tolist() == [[True], [False]] and memory.started.all()


def test_exact_sensors_pass_the_state_through_and_the_filtered_reference_is_the_reference():
    import auv_env
    from baselines import ConsensusGyroPolicy

    f = KalmanStateFilter(0.1, 0.0, 0.0, 0.0)
    assert f.passthrough
    env = auv_env.parallel_env("multi_obstacle")
    env.reset(seed=0)
    state = env.perceived_state()
    reference = ConsensusGyroPolicy(env.scenario)
    filtered = FilteredPolicy(ConsensusGyroPolicy(env.scenario), KalmanStateFilter.for_scenario(env.scenario))
    assert np.array_equal(reference(state), filtered(state))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": 0.0}, "dt"),
        ({"position_noise": -0.1}, "position_noise"),
        ({"velocity_noise": float("nan")}, "velocity_noise"),
        ({"acceleration_noise": 0.0}, "acceleration_noise"),
        ({"angular_acceleration_noise": -1.0}, "angular_acceleration_noise"),
    ],
)
def test_bad_filter_settings_are_named(kwargs, match):
    args = {"dt": 0.1, "position_noise": 0.05, "velocity_noise": 0.02, "angular_rate_noise": 0.005, **kwargs}
    with pytest.raises(ValueError, match=match):
        KalmanStateFilter(**args)


def test_the_filtered_reference_beats_the_reference_on_the_noise_floor():
    """formation_disturbed: the reference's error is mostly its response to sensing noise."""
    from training.contenders import load_contender
    from training.episodes import run_episode

    ref = [
        run_episode(load_contender("reference"), "formation_disturbed", s)["rms_formation_error"]
        for s in (5000, 5001)
    ]
    fil = [
        run_episode(load_contender("filtered"), "formation_disturbed", s)["rms_formation_error"]
        for s in (5000, 5001)
    ]
    assert np.mean(fil) < 0.8 * np.mean(ref)


def test_the_filters_defaults_are_the_validation_choice_on_record():
    """docs/study/filter_selection.md (auv-env study select-filter) ranks the settings on validation
    seeds; the defaults must be its first row, or the table is stale."""
    import re
    from pathlib import Path

    from baselines import state_filter

    table = (Path(__file__).resolve().parent.parent / "docs" / "study" / "filter_selection.md").read_text()
    first = re.search(r"^\| ([0-9.e-]+) \| ([0-9.e-]+) \| [0-9.]+ \| \d+ \|$", table, re.M)
    assert first is not None
    assert float(first.group(1)) == state_filter.ACCELERATION_NOISE
    assert float(first.group(2)) == state_filter.ANGULAR_ACCELERATION_NOISE
