"""Kirchhoff dynamics and RKMK4: order, structure preservation, invariants, and an independent oracle."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from auv_env import lie
from auv_env.dynamics import VehicleParams, body_acceleration, kinetic_energy, rkmk4_step, spatial_momentum

PAPER = VehicleParams.paper()
# A vehicle with full (non-diagonal) inertia, small enough that its rotation is fast and nonlinear.
GENERIC = VehicleParams(
    inertia=[[2.0, 0.1, -0.2], [0.1, 3.0, 0.15], [-0.2, 0.15, 4.0]],
    mass=[[5.0, 0.2, 0.0], [0.2, 7.0, -0.1], [0.0, -0.1, 9.0]],
    damping=[0.3, 0.2, 0.4, 0.5, 0.8, 0.6],
)
FREE = GENERIC.replace(damping=np.zeros(6))
TUMBLING = np.array([0.9, -1.3, 0.7, 1.5, -0.4, 0.8])
WRENCH = np.array([0.2, -0.1, 0.3, 1.0, 0.5, -0.2])


def integrate(params, xi0, wrench, duration, dt, g0=None):
    g0 = np.eye(4) if g0 is None else g0
    return rkmk4_step(g0, xi0, wrench, params, dt, substeps=round(duration / dt))


def state_error(a, b):
    (ga, xa), (gb, xb) = a, b
    return np.linalg.norm(lie.se3_log(lie.se3_inv(ga) @ gb)) + np.linalg.norm(xa - xb)


def test_rkmk4_is_fourth_order_on_a_tumbling_translating_body():
    ref = integrate(GENERIC, TUMBLING, WRENCH, 4.0, 0.2 / 64)
    errors = [state_error(integrate(GENERIC, TUMBLING, WRENCH, 4.0, dt), ref) for dt in (0.2, 0.1, 0.05)]
    ratios = [errors[0] / errors[1], errors[1] / errors[2]]
    # 16 per halving for a 4th-order method; +-25% covers the pre-asymptotic regime at these dt
    assert all(12 < r < 20 for r in ratios), (errors, ratios)


def test_attitude_stays_orthonormal_over_1e5_steps_while_euler_drifts():
    g, _ = integrate(GENERIC, TUMBLING, WRENCH, 1e5 * 0.01, 0.01)
    R = g[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12

    # explicit Euler on the matrix entries of the same motion drifts off SO(3)
    R_e = np.eye(3)
    xi = TUMBLING.copy()
    for _ in range(10_000):
        R_e = R_e + 0.01 * R_e @ lie.hat(xi[:3])
        xi = xi + 0.01 * body_acceleration(xi, WRENCH, GENERIC)
    assert np.abs(R_e.T @ R_e - np.eye(3)).max() > 1e-3


def _rkmk4_uncorrected(g, xi, wrench, params, dt, steps):
    """RKMK4 written out from the public Lie functions, without the kernel's round-off retraction."""
    for _ in range(steps):
        k, b = [xi], [body_acceleration(xi, wrench, params)]
        for h in (0.5 * dt, 0.5 * dt, dt):
            stage = xi + h * b[-1]
            k.append(lie.dexp_inv_body(h * k[-1], stage))
            b.append(body_acceleration(stage, wrench, params))
        u = dt / 6 * (k[0] + 2 * k[1] + 2 * k[2] + k[3])
        xi = xi + dt / 6 * (b[0] + 2 * b[1] + 2 * b[2] + b[3])
        g = g @ lie.se3_exp(u)
    return g, xi


def test_rkmk4_stays_on_the_group_without_its_round_off_correction():
    # The kernel applies one Newton-Schulz step per step, which would also keep Euler plus a projection
    # on SO(3); without it, the Lie-group update alone keeps R orthonormal to round-off.
    one = _rkmk4_uncorrected(np.eye(4), TUMBLING, WRENCH, GENERIC, 0.01, 1)
    kernel = integrate(GENERIC, TUMBLING, WRENCH, 0.01, 0.01)
    assert state_error(one, kernel) < 1e-14  # the same scheme as the compiled one
    g, _ = _rkmk4_uncorrected(np.eye(4), TUMBLING, WRENCH, GENERIC, 0.01, 20_000)
    R = g[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
    # the same update on the matrix entries (first-order, no exponential) leaves the group
    R_e, xi = np.eye(3), TUMBLING.copy()
    for _ in range(2_000):
        R_e = R_e + 0.01 * R_e @ lie.hat(xi[:3])
        xi = xi + 0.01 * body_acceleration(xi, WRENCH, GENERIC)
    assert np.abs(R_e.T @ R_e - np.eye(3)).max() > 1e-3


def _invariant_drift(dt, duration=10.0):
    """Largest relative drift of kinetic energy and spatial momentum in free motion."""
    g, xi = np.eye(4), TUMBLING.copy()
    e0, p0 = kinetic_energy(xi, FREE), spatial_momentum(g, xi, FREE)
    de = dp = 0.0
    for _ in range(round(duration / dt)):
        g, xi = rkmk4_step(g, xi, np.zeros(6), FREE, dt)
        de = max(de, abs(kinetic_energy(xi, FREE) - e0) / e0)
        dp = max(dp, np.abs(spatial_momentum(g, xi, FREE) - p0).max() / np.abs(p0).max())
    return de, dp


def test_free_motion_conserves_energy_and_spatial_momentum_to_integrator_accuracy():
    coarse, fine = _invariant_drift(0.02), _invariant_drift(0.01)
    # integrator accuracy: small, and shrinking like dt^4 (16x per halving; 10x leaves margin)
    assert fine[0] < 5e-9 and fine[1] < 2e-7, fine
    assert coarse[0] / fine[0] > 10 and coarse[1] / fine[1] > 10, (coarse, fine)


@pytest.mark.parametrize("params", [GENERIC, PAPER], ids=["generic", "paper"])
def test_energy_never_increases_with_damping(params):
    g, xi = np.eye(4), TUMBLING.copy()
    energy = [kinetic_energy(xi, params)]
    for _ in range(2000):
        g, xi = rkmk4_step(g, xi, np.zeros(6), params, 0.05)
        energy.append(kinetic_energy(xi, params))
    energy = np.array(energy)
    assert (np.diff(energy) <= 1e-12 * energy[0]).all()
    assert energy[-1] < energy[0]


def _reference_solution(params, xi0, wrench, duration):
    """solve_ivp (DOP853, tight tolerances) on the quaternion form ``q_dot = q * (0, Omega) / 2``."""

    def rhs(_, y):
        q, xi = y[:4], y[7:]
        R = Rotation.from_quat(q, scalar_first=True).as_matrix()
        w = xi[:3]
        qw, qv = q[0], q[1:]
        q_dot = 0.5 * np.concatenate([[-qv @ w], qw * w + np.cross(qv, w)])
        return np.concatenate([q_dot, R @ xi[3:], body_acceleration(xi, wrench, params)])

    y0 = np.concatenate([[1, 0, 0, 0], np.zeros(3), xi0])
    sol = solve_ivp(rhs, (0, duration), y0, method="DOP853", rtol=1e-13, atol=1e-13)
    q, x, xi = sol.y[:4, -1], sol.y[4:7, -1], sol.y[7:, -1]
    g = np.eye(4)
    g[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q), scalar_first=True).as_matrix()
    g[:3, 3] = x
    return g, xi


@pytest.mark.parametrize("params", [GENERIC, PAPER], ids=["generic", "paper"])
def test_agrees_with_an_independent_high_accuracy_integration_over_10_s(params):
    wrench = WRENCH * (1000 if params is PAPER else 1)
    g_ref, xi_ref = _reference_solution(params, TUMBLING, wrench, 10.0)
    g, xi = integrate(params, TUMBLING, wrench, 10.0, 0.002)
    assert np.abs(g - g_ref).max() < 1e-8
    assert np.abs(xi - xi_ref).max() < 1e-8


def test_written_out_equations_match_the_compact_form():
    # M v_dot = M v x Omega - D_v v + u ;  J Omega_dot = J Omega x Omega + M v x v - D_Omega Omega + tau
    xi = TUMBLING
    J, M, D = GENERIC.inertia, GENERIC.mass, GENERIC.damping
    w, v = xi[:3], xi[3:]
    rhs_w = np.cross(J @ w, w) + np.cross(M @ v, v) - (D @ xi)[:3] + WRENCH[:3]
    rhs_v = np.cross(M @ v, w) - (D @ xi)[3:] + WRENCH[3:]
    acc = body_acceleration(xi, WRENCH, GENERIC)
    assert np.allclose(J @ acc[:3], rhs_w, atol=1e-12)
    assert np.allclose(M @ acc[3:], rhs_v, atol=1e-12)


def test_current_acts_through_damping_on_the_relative_velocity():
    current = np.array([0.5, -0.2, 0.0])
    g = lie.se3_from_rotvec([0.0, 0.0, 0.7], [0.0, 0.0, 0.0])
    xi = np.concatenate([np.zeros(3), g[:3, :3].T @ current])
    # moving with the water, the damping vanishes and only the inertial (Munk) terms are left
    with_current = body_acceleration(xi, np.zeros(6), GENERIC, pose=g, current=current)
    assert np.allclose(with_current, body_acceleration(xi, np.zeros(6), FREE), atol=1e-15)
    assert not np.allclose(body_acceleration(xi, np.zeros(6), GENERIC), with_current)
    # with isotropic mass there is no Munk moment, so the body drifts with the water exactly
    round_body = GENERIC.replace(mass=[6.0, 6.0, 6.0])
    g1, xi1 = rkmk4_step(g, xi, np.zeros(6), round_body, 0.1, current=current, substeps=50)
    assert np.allclose(xi1, xi, atol=1e-12)
    assert np.allclose(g1[:3, 3], 5.0 * current, atol=1e-10)


def test_quadratic_damping_dissipates():
    params = PAPER.replace(damping_quadratic=[100, 500, 500, 200, 800, 800])
    xi = TUMBLING.copy()
    energy = [kinetic_energy(xi, params)]
    g = np.eye(4)
    for _ in range(200):
        g, xi = rkmk4_step(g, xi, np.zeros(6), params, 0.1)
        energy.append(kinetic_energy(xi, params))
    assert (np.diff(energy) < 0).all()


def test_batched_step_matches_single_steps_and_disturbance_adds_to_wrench():
    rng = np.random.default_rng(0)
    g = lie.se3_exp(rng.normal(size=(2, 3, 6)))
    xi = rng.normal(size=(2, 3, 6))
    u = rng.normal(size=(2, 3, 6)) * 100
    d = rng.normal(size=6) * 100
    gb, xb = rkmk4_step(g, xi, u, PAPER, 0.1, disturbance=d)
    g1, x1 = rkmk4_step(g[1, 2], xi[1, 2], u[1, 2] + d, PAPER, 0.1)
    assert gb.shape == (2, 3, 4, 4) and xb.shape == (2, 3, 6)
    assert np.array_equal(gb[1, 2], g1) and np.array_equal(xb[1, 2], x1)


def test_the_diagonal_vehicles_path_gives_the_general_paths_numbers():
    """RKMK4 skips the products with the zero entries of a diagonal J, M and D (the paper's vehicle):
    the same numbers as the general path, with quadratic damping, a current and substeps."""
    vehicle = PAPER.replace(damping_quadratic=[3000, 8000, 8000, 150, 1500, 1500])
    assert vehicle.diagonal and not GENERIC.diagonal
    general = vehicle.replace()
    object.__setattr__(general, "diagonal", False)  # the same vehicle through the general path
    rng = np.random.default_rng(3)
    g = lie.se3_exp(rng.normal(size=(64, 6)))
    xi = rng.normal(size=(64, 6)) * [0.3, 0.3, 0.3, 2.0, 2.0, 2.0]
    xi[:8] = 0.0  # at rest, and exact zeros in some entries
    xi[8:16, ::2] = -0.0
    u = rng.normal(size=(64, 6)) * 2000
    current = rng.normal(size=(64, 3)) * 0.5
    current[:32] = 0.0
    for kwargs in (dict(), dict(current=current, substeps=3)):
        fast = rkmk4_step(g, xi, u, vehicle, 0.1, **kwargs)
        slow = rkmk4_step(g, xi, u, general, 0.1, **kwargs)
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1])


# ---- bad input ------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(inertia=[[1, 2, 0], [0, 1, 0], [0, 0, 1]]), "inertia"),
        (dict(inertia=[1, -1, 1]), "inertia"),
        (dict(mass=[1, 0, 1]), "mass"),
        (dict(mass=[1, 2]), "mass"),
        (dict(mass=[1, np.nan, 1]), "mass"),
        (dict(damping=[0, 0, 0, -0.1, 0, 0]), "damping"),
        (dict(damping=np.ones((5, 5))), "damping"),
        (dict(damping_quadratic=[-1, 0, 0, 0, 0, 0]), "damping_quadratic"),
        (dict(max_force=[1, 0, 1]), "max_force"),
        (dict(max_torque=[1, np.inf, 1]), "max_torque"),
        (dict(inertia="heavy"), "inertia"),
    ],
)
def test_invalid_vehicle_params_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=rf"VehicleParams\.{field}\b"):
        VehicleParams.paper(**kwargs)


def test_vehicle_params_are_frozen():
    with pytest.raises(AttributeError):
        PAPER.mass = np.eye(3)
    with pytest.raises(ValueError):
        PAPER.mass[0, 0] = 1.0


@pytest.mark.parametrize(
    "args, error, message",
    [
        ((np.eye(3), np.zeros(6), np.zeros(6)), ValueError, r"pose must have shape"),
        ((np.eye(4), np.zeros(5), np.zeros(6)), ValueError, r"twist must have shape"),
        ((np.eye(4), np.zeros(6), np.zeros((2, 6))), ValueError, r"batch shape"),
        ((np.eye(4), np.full(6, np.nan), np.zeros(6)), ValueError, r"finite"),
        ((np.eye(4), np.zeros(6), np.array([0, 0, 0, np.inf, 0, 0])), ValueError, r"finite"),
    ],
)
def test_rkmk4_step_rejects_bad_input_and_leaves_it_untouched(args, error, message):
    copies = [np.array(a, copy=True) for a in args]
    with pytest.raises(error, match=message):
        rkmk4_step(*args, PAPER, 0.1)
    for a, c in zip(args, copies, strict=True):
        assert np.array_equal(a, c, equal_nan=True)


@pytest.mark.parametrize("dt", [0.0, -0.1, np.nan, np.inf])
def test_rkmk4_step_rejects_bad_dt(dt):
    with pytest.raises(ValueError, match="dt"):
        rkmk4_step(np.eye(4), np.zeros(6), np.zeros(6), PAPER, dt)


def test_overflow_is_reported_not_returned_as_nan():
    with pytest.raises(FloatingPointError):
        rkmk4_step(np.eye(4), np.full(6, 1e150), np.zeros(6), FREE, 1.0)


def test_saturate_is_a_per_axis_clip_and_leaves_unlimited_axes_alone():
    from auv_env.dynamics import saturate

    vehicle = VehicleParams.paper(max_force=[100.0, 50.0, 50.0])  # torques unlimited
    rng = np.random.default_rng(3)
    wrench = rng.normal(scale=200.0, size=(4, 3, 6))
    wrench[0, 0, 4] = np.nan
    expected = wrench.copy()
    expected[..., 3:] = np.clip(wrench[..., 3:], -vehicle.max_force, vehicle.max_force)
    out = saturate(wrench, vehicle)
    np.testing.assert_array_equal(out, expected)  # NaN propagates as in np.clip
    assert out is not wrench and np.isnan(wrench[0, 0, 4])  # the input is untouched
    free = VehicleParams.paper()
    assert saturate(wrench, free) is wrench  # nothing to clip: no copy


def test_rkmk4_step_where_matches_rkmk4_step_on_the_masked_vehicles_and_leaves_the_others():
    from auv_env.dynamics import rkmk4_step_where, saturate

    vehicle = VehicleParams.paper(max_force=[300.0, 300.0, 300.0], max_torque=[50.0, 50.0, 50.0])
    rng = np.random.default_rng(5)
    pose = lie.se3_exp(rng.normal(size=(4, 3, 6)))
    twist = rng.normal(scale=0.3, size=(4, 3, 6))
    wrench = rng.normal(scale=500.0, size=(4, 3, 6))
    mask = rng.random((4, 3)) < 0.5
    expected = rkmk4_step(pose[mask], twist[mask], saturate(wrench[mask], vehicle), vehicle, 0.05, substeps=2)
    new_pose, new_twist = pose.copy(), twist.copy()
    rkmk4_step_where(mask, new_pose, new_twist, wrench, vehicle, 0.05, substeps=2, limit=vehicle.saturation)
    np.testing.assert_array_equal(new_pose[mask], expected[0])  # bit for bit
    np.testing.assert_array_equal(new_twist[mask], expected[1])
    np.testing.assert_array_equal(new_pose[~mask], pose[~mask])
    np.testing.assert_array_equal(new_twist[~mask], twist[~mask])
    bad = twist.copy()
    bad[mask.nonzero()[0][0], mask.nonzero()[1][0], 2] = np.nan
    with pytest.raises(ValueError, match="must be finite"):
        rkmk4_step_where(mask, pose.copy(), bad, wrench, vehicle, 0.05)


@pytest.mark.parametrize("params", [GENERIC, PAPER], ids=["generic", "paper"])
@pytest.mark.parametrize("substeps", [1, 3])
def test_vehicles_in_lanes_give_the_numbers_of_one_at_a_time(params, substeps):
    """RKMK4 takes blocks of LANES vehicles in a lane-major scratch (vectorized): a vehicle's numbers do not
    depend on its block or its neighbours, bit for bit against the same vehicles one per call (one lane
    used, the others padding), at rest, near the small-angle switch and near pi per step, with and without
    a current in the block, with a non-finite input in a block (reported, its outputs left alone), an
    overflow, and a tail shorter than a block."""
    from auv_env.dynamics.rigid_body import LANES, _advance_range

    n = 4 * LANES + 5
    rng = np.random.default_rng(11)
    g = lie.se3_exp(rng.normal(size=(n, 6)) * 2.0)
    xi = rng.normal(size=(n, 6)) * [0.5, 0.5, 0.5, 2.0, 2.0, 2.0]
    xi[0:3] = 0.0
    xi[3, ::2] = -0.0
    xi[4:8, :3] = (
        np.array([1.0, -2.0, 0.5]) / np.sqrt(5.25) * np.array([[0.99e-2], [1.01e-2], [1e-9], [1e-5]])
    )
    xi[8:11, :3] = [[31.0, 0.0, 0.0], [0.0, 31.4, 0.0], [18.0, -18.0, 18.0]]  # near pi per 0.1 s step
    wrench = rng.normal(size=(n, 6)) * 50.0
    current = np.zeros((n, 3))
    current[LANES + 3 : 2 * LANES : 2] = rng.normal(size=(len(range(LANES + 3, 2 * LANES, 2)), 3)) * 0.4
    current[3 * LANES : 4 * LANES] = [0.3, -0.1, 0.05]
    twist_bad = 2 * LANES + 7
    xi[twist_bad, 4] = np.nan
    xi[12] = 1e150  # overflows
    args = (
        g, xi, wrench, current, params.generalised_inertia, params.generalised_inertia_inv, params.damping,
        params.damping_quadratic, params.diagonal, 0.1, substeps,
    )  # fmt: skip

    def run(ranges):
        pose_out, twist_out = np.full((n, 4, 4), 7.0), np.full((n, 6), 7.0)
        status = np.full(n, -1, dtype=np.int8)
        worst = max(
            _advance_range(*args, pose_out, twist_out, status, np.int64(lo), np.int64(hi))
            for lo, hi in ranges
        )
        return pose_out, twist_out, status, worst

    blocks = run([(0, n)])
    one_at_a_time = run([(a, a + 1) for a in range(n)])
    assert blocks[3] == one_at_a_time[3] == 2  # the non-finite input wins
    assert blocks[2][twist_bad] == 2 and blocks[2][12] == 1 and np.count_nonzero(blocks[2]) == 2
    assert np.all(blocks[0][twist_bad] == 7.0) and np.all(blocks[1][twist_bad] == 7.0)  # left alone
    for got, want in zip(blocks[:3], one_at_a_time[:3], strict=True):
        assert got.tobytes() == want.tobytes()
