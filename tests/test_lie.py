"""SO(3)/SE(3): accuracy at every angle, the identities of design section 2, and two independent oracles."""

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from auv_env import lie
from auv_env.lie.kernels import SMALL_ANGLE

pytr = pytest.importorskip("pytransform3d.transformations")

AXES = [np.array(a, float) for a in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 2, 3], [-0.3, 0.9, -0.2])]
ANGLES = [
    0.0,
    1e-12,
    1e-8,
    SMALL_ANGLE * (1 - 1e-9),
    SMALL_ANGLE,
    SMALL_ANGLE * (1 + 1e-9),
    np.pi / 2,
    np.pi - 1e-2,
    np.pi - 1e-6,
    np.pi - 1e-8,
    np.pi,
]


def rotvec(axis, angle):
    return axis / np.linalg.norm(axis) * angle


@pytest.mark.parametrize("angle", ANGLES)
@pytest.mark.parametrize("axis", AXES, ids=lambda a: str(a.tolist()))
def test_so3_exp_log_round_trip_at_every_angle(axis, angle):
    R = Rotation.from_rotvec(rotvec(axis, angle)).as_matrix()
    assert np.abs(lie.so3_exp(lie.so3_log(R)) - R).max() < 1e-12


@pytest.mark.parametrize("angle", ANGLES[:-1])
@pytest.mark.parametrize("axis", AXES, ids=lambda a: str(a.tolist()))
def test_so3_log_recovers_the_rotation_vector(axis, angle):
    w = rotvec(axis, angle)
    # away from pi the log is unique; relative to its size it must be exact to round-off
    assert np.abs(lie.so3_log(lie.so3_exp(w)) - w).max() < 1e-14


def test_textbook_acos_log_would_fail_where_ours_does_not():
    w = rotvec(AXES[3], np.pi - 1e-8)
    R = lie.so3_exp(w)
    acos_angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    ours = np.linalg.norm(lie.so3_log(R))
    assert abs(ours - (np.pi - 1e-8)) < 1e-14
    assert abs(acos_angle - (np.pi - 1e-8)) > 1e-9  # the precision the acos route loses


def test_so3_log_at_exactly_pi_is_a_valid_logarithm():
    for axis in AXES:
        a = axis / np.linalg.norm(axis)
        R = 2 * np.outer(a, a) - np.eye(3)  # exact rotation by pi
        w = lie.so3_log(R)
        assert abs(np.linalg.norm(w) - np.pi) < 1e-14
        assert abs(abs(w @ a) - np.pi) < 1e-13
        assert np.abs(lie.so3_exp(w) - R).max() < 1e-15 * 10


def test_so3_exp_matches_scipy_on_a_batch():
    rng = np.random.default_rng(0)
    w = rng.normal(size=(4, 50, 3)) * 2
    assert (
        np.abs(lie.so3_exp(w) - Rotation.from_rotvec(w.reshape(-1, 3)).as_matrix().reshape(4, 50, 3, 3)).max()
        < 1e-14
    )


def test_so3_log_matches_scipy_on_a_batch():
    rng = np.random.default_rng(1)
    R = Rotation.random(200, random_state=rng).as_matrix()
    assert np.abs(lie.so3_log(R) - Rotation.from_matrix(R).as_rotvec()).max() < 1e-12


# ---- hypothesis strategies: generic, near identity and near pi -----------------------------------
finite = st.floats(-1.0, 1.0, allow_nan=False)
unit_vector = (
    arrays(np.float64, 3, elements=finite)
    .filter(lambda a: np.linalg.norm(a) > 1e-3)
    .map(lambda a: a / np.linalg.norm(a))
)
angle = st.one_of(
    st.floats(0.0, np.pi - 1e-3),
    st.floats(0.0, 1e-6),
    st.floats(SMALL_ANGLE * 0.5, SMALL_ANGLE * 2),
    st.floats(np.pi - 1e-3, np.pi - 1e-9),
)
rot = st.builds(lambda a, t: a * t, unit_vector, angle)
translation = arrays(np.float64, 3, elements=st.floats(-10.0, 10.0))
twist = st.builds(lambda w, v: np.concatenate([w, v]), rot, translation)
pose = twist.map(lie.se3_exp)


@settings(max_examples=200, deadline=None)
@given(twist)
def test_se3_log_inverts_exp_below_pi(xi):
    scale = 1 + np.linalg.norm(xi)
    err = np.abs(lie.se3_log(lie.se3_exp(xi)) - xi).max()
    # near pi the log's V^-1 amplifies round-off by about 1 / (pi - t)
    t = np.linalg.norm(xi[:3])
    assert err < 1e-12 * scale / max(np.pi - t, 1e-3) ** 0.5 + 1e-13 * scale


@settings(max_examples=200, deadline=None)
@given(pose)
def test_se3_exp_inverts_log(g):
    assert np.abs(lie.se3_exp(lie.se3_log(g)) - g).max() < 1e-11 * (1 + np.abs(g).max())


@settings(max_examples=150, deadline=None)
@given(pose, twist)
def test_conjugation_is_the_adjoint(g, xi):
    lhs = g @ lie.se3_exp(xi) @ lie.se3_inv(g)
    rhs = lie.se3_exp(lie.Ad(g) @ xi)
    assert np.abs(lhs - rhs).max() < 1e-10 * (1 + np.abs(g).max()) ** 2


@settings(max_examples=150, deadline=None)
@given(pose, pose)
def test_adjoint_is_a_homomorphism(g, h):
    assert (
        np.abs(lie.Ad(g @ h) - lie.Ad(g) @ lie.Ad(h)).max()
        < 1e-11 * (1 + np.abs(g).max() + np.abs(h).max()) ** 2
    )


@settings(max_examples=150, deadline=None)
@given(pose, twist)
@example(  # found by CI: a small entry of Ad(g) computed by cancellation
    g=lie.se3_exp(np.array([0.0, 2.20970869, 2.20970869, 0.0, 0.0, 0.0])),
    a=np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]),
)
def test_ad_of_adjoint_is_conjugated_ad(g, a):
    # Ad(g)^-1 = Ad(g^-1) exactly: no matrix inversion. The error is round-off, norm-wise: Ad(g)'s own
    # entries come out of exp with errors relative to the whole matrix (a small entry is a cancellation),
    # so the bound is a few ulps of |Ad(g)| |ad(a)| |Ad(g^-1)| in the max norm, times the 6-term sums
    Adg, Adg_inv = lie.Ad(g), lie.Ad(lie.se3_inv(g))
    lhs = lie.ad(Adg @ a)
    rhs = Adg @ lie.ad(a) @ Adg_inv
    scale = np.abs(Adg).max() * np.abs(lie.ad(a)).max() * np.abs(Adg_inv).max()
    assert np.abs(lhs - rhs).max() <= 64 * np.finfo(float).eps * 36 * scale + 1e-300


@settings(max_examples=150, deadline=None)
@given(twist)
def test_adjoint_of_exp_fixes_its_generator(xi):
    assert np.abs(lie.Ad(lie.se3_exp(xi)) @ xi - xi).max() < 1e-11 * (1 + np.abs(xi).max()) ** 2


@settings(max_examples=100, deadline=None)
@given(twist, twist)
def test_bracket_coad_dexp_inv_match_their_matrix_forms(a, b):
    assert np.allclose(lie.bracket(a, b), lie.ad(a) @ b, atol=1e-12, rtol=0)
    assert np.allclose(lie.coad(a, b), lie.ad(a).T @ b, atol=1e-12, rtol=0)
    ada = lie.ad(a)
    assert np.allclose(lie.dexp_inv(a, b), b - ada @ b / 2 + ada @ ada @ b / 12, atol=1e-11, rtol=0)


@settings(max_examples=100, deadline=None)
@given(pose, twist)
def test_adjoint_apply_matches_the_matrix(g, xi):
    assert np.allclose(lie.Ad_apply(g, xi), lie.Ad(g) @ xi, atol=1e-12, rtol=0)
    assert np.allclose(lie.Ad_inv_apply(g, xi), np.linalg.solve(lie.Ad(g), xi), atol=1e-9, rtol=0)


@settings(max_examples=100, deadline=None)
@given(twist)
def test_hat_vee_round_trips(xi):
    assert np.array_equal(lie.vee6(lie.hat6(xi)), xi)
    assert np.array_equal(lie.vee(lie.hat(xi[:3])), xi[:3])
    assert np.allclose(lie.hat(xi[:3]) @ xi[3:], np.cross(xi[:3], xi[3:]), atol=1e-13)


@settings(max_examples=100, deadline=None)
@given(pose)
def test_inverse_and_compose(g):
    assert np.abs(lie.se3_compose(g, lie.se3_inv(g)) - np.eye(4)).max() < 1e-12 * (1 + np.abs(g).max())


@settings(max_examples=50, deadline=None)
@given(pose, pose, twist, twist)
def test_array_kernels_may_write_over_their_inputs(g, h, a, b):
    """The ``*_into`` kernels load their tuple form's inputs before they store: ``out`` may be an input."""
    from auv_env.lie import kernels as lk

    out = np.empty((4, 4))
    lk.se3_compose_into(g, h, out)
    aliased = g.copy()
    lk.se3_compose_into(aliased, h, aliased)
    assert np.array_equal(aliased, out)
    assert np.array_equal(out, lie.se3_compose(g, h))
    for kernel, reference in ((lk.bracket_into, lie.bracket), (lk.coad_into, lie.coad)):
        aliased = b.copy()
        kernel(a, aliased, aliased)
        assert np.array_equal(aliased, reference(a, b))
    R = g[:3, :3].copy()
    retracted = R.copy()
    lk.so3_retract_roundoff(retracted)
    assert np.abs(retracted - R).max() < 1e-14  # a rotation within round-off of SO(3) barely moves


# ---- the independent SE(3) oracle: pytransform3d, whose screw coordinates are (omega, v) as ours ----
@settings(max_examples=100, deadline=None)
@given(twist)
def test_se3_exp_matches_pytransform3d(xi):
    assert np.abs(lie.se3_exp(xi) - pytr.transform_from_exponential_coordinates(xi)).max() < 1e-10


@settings(max_examples=100, deadline=None)
@given(pose)
def test_adjoint_matches_pytransform3d(g):
    # pytransform3d's adjoint acts on (omega, v) screw coordinates, as ours does
    assert np.abs(lie.Ad(g) - pytr.adjoint_from_transform(g)).max() < 1e-12 * (1 + np.abs(g).max())


def test_se3_log_matches_pytransform3d_away_from_pi():
    rng = np.random.default_rng(3)
    for _ in range(100):
        xi = np.concatenate([rng.normal(size=3), rng.normal(size=3) * 5])
        xi[:3] *= min(1.0, 3.0 / np.linalg.norm(xi[:3]))
        g = lie.se3_exp(xi)
        assert np.abs(lie.se3_log(g) - pytr.exponential_coordinates_from_transform(g)).max() < 1e-9


# ---- batching and bad input -----------------------------------------------------------------------
def test_functions_are_batched_over_leading_axes_and_broadcast():
    rng = np.random.default_rng(4)
    xi = rng.normal(size=(2, 3, 6))
    g = lie.se3_exp(xi)
    assert g.shape == (2, 3, 4, 4)
    assert np.allclose(g[1, 2], lie.se3_exp(xi[1, 2]))
    assert lie.Ad(g).shape == (2, 3, 6, 6)
    assert lie.Ad_apply(g, xi[0, 0]).shape == (2, 3, 6)
    assert lie.bracket(xi, xi[0]).shape == (2, 3, 6)
    assert lie.so3_exp(np.zeros((0, 3))).shape == (0, 3, 3)


def test_functions_do_not_modify_their_input():
    g = lie.se3_exp(np.array([0.3, -0.2, 0.5, 1.0, 2.0, 3.0]))
    before = g.copy()
    lie.se3_log(g)
    lie.Ad(g)
    lie.se3_inv(g)
    assert np.array_equal(g, before)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: lie.so3_exp(np.zeros(4)), r"shape \(\.\.\., 3\)"),
        (lambda: lie.so3_log(np.eye(4)), r"shape \(\.\.\., 3, 3\)"),
        (lambda: lie.se3_exp(np.zeros((2, 3))), r"shape \(\.\.\., 6\)"),
        (lambda: lie.se3_log(np.eye(3)), r"shape \(\.\.\., 4, 4\)"),
        (lambda: lie.Ad(np.zeros(6)), r"shape \(\.\.\., 4, 4\)"),
        (lambda: lie.so3_exp([np.nan, 0, 0]), "non-finite"),
        (lambda: lie.se3_exp([0, 0, 0, np.inf, 0, 0]), "non-finite"),
        (lambda: lie.so3_log(2 * np.eye(3)), "not a rotation"),
        (lambda: lie.so3_log(-np.eye(3)), "not a rotation"),
        (lambda: lie.se3_log(np.ones((4, 4))), "not a pose"),
        (lambda: lie.Ad(np.diag([1.0, 1.0, 1.0, 2.0])), "not a pose"),
    ],
)
def test_bad_input_is_a_value_error(call, message):
    with pytest.raises(ValueError, match=message):
        call()


@settings(max_examples=100, deadline=None)
@given(twist, twist)
def test_dexp_inv_forms_are_the_derivatives_of_log_in_their_trivialisations(u, a):
    # u small enough that the truncation's error O(|u|^3 |a|) sits far below the O(|u| |a|) sign term
    u = 0.05 * u / (1.0 + np.abs(u).max())
    h = 1e-6
    body = lie.se3_log(lie.se3_exp(u) @ lie.se3_exp(h * a)) - lie.se3_log(
        lie.se3_exp(u) @ lie.se3_exp(-h * a)
    )
    left = lie.se3_log(lie.se3_exp(h * a) @ lie.se3_exp(u)) - lie.se3_log(
        lie.se3_exp(-h * a) @ lie.se3_exp(u)
    )
    scale = 1.0 + np.abs(a).max()
    tol = 1e-4 * np.abs(u).max() ** 2 * scale + 1e-8 * scale
    assert np.abs(body / (2 * h) - lie.dexp_inv_body(u, a)).max() < tol
    assert np.abs(left / (2 * h) - lie.dexp_inv(u, a)).max() < tol
    # and the two differ by the first-order term, which the tolerance could not hide
    if np.abs(lie.bracket(u, a)).max() > 1e3 * tol:
        assert np.abs(body / (2 * h) - lie.dexp_inv(u, a)).max() > tol
