"""Obstacle geometry: 3D clearance and the in-plane section of design section 7, with its edge cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import auv_env
from auv_env import lie
from auv_env.world import INSIDE, NO_SECTION, ON_SURFACE, OUTSIDE, Obstacles, clearance, plane_sections


def pose_at(position, rotvec=(0.0, 0.0, 0.0)):
    return lie.se3_from_rotvec(np.asarray(rotvec, float), np.asarray(position, float))


def test_clearance_is_distance_to_the_surface():
    c = clearance([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0]], [[3.0, 4.0, 0.0]], [2.0])
    assert c.shape == (2, 1)
    assert np.allclose(c[:, 0], [3.0, np.hypot(2, 4) - 2])


def test_horizontal_section_of_the_paper_geometry():
    # AUV at z = -5, sphere of radius 2 centred 1.2 m above: the section has radius sqrt(4 - 1.44) = 1.6
    sec = plane_sections(pose_at([0.0, 0.0, -5.0])[None], [[5.0, 0.0, -3.8]], [2.0])
    assert sec.status[0, 0] == OUTSIDE
    assert np.isclose(sec.distance[0, 0], 5.0 - 1.6)
    assert np.allclose(sec.d_world[0, 0], [3.4, 0.0, 0.0])
    assert np.allclose(sec.d_plane[0, 0], [3.4, 0.0])


def test_section_follows_the_body_plane_when_the_auv_rolls():
    # rolled by 90 degrees about b1, the b1-b2 plane is the inertial x-z plane
    sec = plane_sections(pose_at([0.0, 0.0, 0.0], [np.pi / 2, 0, 0])[None], [[0.0, 0.0, 5.0]], [1.0])
    assert sec.status[0, 0] == OUTSIDE
    assert np.isclose(sec.distance[0, 0], 4.0)
    # the obstacle is along +z = +b2 after the roll
    assert np.allclose(sec.d_plane[0, 0], [0.0, 4.0], atol=1e-12)
    vertical = plane_sections(
        pose_at([0.0, 0.0, 0.0], [np.pi / 2, 0, 0])[None], [[0.0, 0.0, 5.0]], [1.0], plane="vertical"
    )
    assert vertical.status[0, 0] == NO_SECTION  # b1-b3 is now the inertial x-y plane, 5 m below


def test_vertical_plane_uses_b1_b3_coordinates():
    sec = plane_sections(pose_at([0.0, 0.0, 0.0])[None], [[3.0, 0.0, 4.0]], [1.0], plane="vertical")
    assert sec.status[0, 0] == OUTSIDE
    assert np.isclose(sec.distance[0, 0], 4.0)
    assert np.allclose(sec.d_plane[0, 0], [3.0 * 0.8, 4.0 * 0.8])


def test_tangent_plane_and_no_section():
    for height in (2.0, 2.5, -2.0):
        sec = plane_sections(pose_at([0.0, 0.0, 0.0])[None], [[4.0, 0.0, height]], [2.0])
        assert sec.status[0, 0] == NO_SECTION
        assert sec.distance[0, 0] == np.inf
        assert np.array_equal(sec.d_world[0, 0], np.zeros(3))
    just_below = plane_sections(pose_at([0.0, 0.0, 0.0])[None], [[4.0, 0.0, 2.0 - 1e-9]], [2.0])
    assert just_below.status[0, 0] == OUTSIDE
    assert np.isfinite(just_below.distance).all()


def test_on_the_surface_and_inside():
    on = plane_sections(pose_at([2.0, 0.0, 0.0])[None], [[0.0, 0.0, 0.0]], [2.0])
    assert on.status[0, 0] == ON_SURFACE and on.distance[0, 0] == 0.0
    inside = plane_sections(pose_at([0.5, 0.0, 0.0])[None], [[0.0, 0.0, 0.0]], [2.0])
    assert inside.status[0, 0] == INSIDE
    assert np.isclose(inside.distance[0, 0], -1.5)
    assert np.allclose(inside.d_world[0, 0], [1.5, 0.0, 0.0])  # to the nearest surface point
    centre = plane_sections(pose_at([0.0, 0.0, 0.0])[None], [[0.0, 0.0, 0.0]], [2.0])
    assert centre.status[0, 0] == INSIDE and centre.distance[0, 0] == -2.0
    for sec in (on, inside, centre):
        assert not np.isnan(sec.d_world).any() and not np.isnan(sec.distance).any()


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-10, 10), min_size=3, max_size=3),
    st.lists(st.floats(-np.pi, np.pi), min_size=3, max_size=3),
    st.lists(st.floats(-10, 10), min_size=3, max_size=3),
    st.floats(0.1, 5.0),
)
def test_section_point_lies_on_the_sphere_and_in_the_plane(x, rv, c, r):
    g = pose_at(x, rv)
    sec = plane_sections(g[None], [c], [r])
    status = sec.status[0, 0]
    assert not np.isnan(sec.distance).any() and not np.isnan(sec.d_world).any()
    if status in (OUTSIDE, INSIDE) and np.any(sec.d_world[0, 0]):
        p = np.asarray(x) + sec.d_world[0, 0]
        # on the sphere; near a tangent plane the circle's radius sqrt(r^2 - h^2) amplifies round-off
        # to sqrt(eps) r, the conditioning of the problem itself
        assert abs(np.linalg.norm(p - c) - r) < 1e-7 * (1 + r)
        assert abs(sec.d_world[0, 0] @ g[:3, 2]) < 1e-9  # in the b1-b2 plane
        assert np.isclose(abs(sec.distance[0, 0]), np.linalg.norm(sec.d_world[0, 0]))
        # outside, the in-plane distance is never below the 3D clearance
        assert status == INSIDE or sec.distance[0, 0] >= clearance(np.asarray(x)[None], [c], [r])[0, 0] - 1e-9


def test_batched_over_auvs_and_obstacles():
    rng = np.random.default_rng(0)
    poses = lie.se3_exp(rng.normal(size=(2, 3, 6)))
    centers = rng.normal(size=(10, 3)) * 3
    radii = rng.uniform(0.5, 2, size=10)
    sec = plane_sections(poses, centers, radii)
    assert sec.d_world.shape == (2, 3, 10, 3) and sec.distance.shape == (2, 3, 10)
    one = plane_sections(poses[1, 2][None], centers[4:5], radii[4:5])
    assert np.array_equal(one.distance[0, 0], sec.distance[1, 2, 4])
    assert clearance(poses[..., :3, 3], centers, radii).shape == (2, 3, 10)


def test_obstacles_move_at_constant_velocity():
    # the simulator moves them a step at a time; after 500 steps that is c0 + v t to round-off
    scn = auv_env.load_scenario("moving_obstacle")
    rollout = auv_env.simulate(scn)
    exact = scn.obstacles.centers + rollout.t[:, None, None] * scn.obstacles.velocities
    assert np.abs(rollout.obstacle_center - exact).max() < 1e-12
    assert np.abs(scn.obstacles.velocities).max() > 0.1  # it does move
    assert len(Obstacles(centers=np.zeros((0, 3)), radii=[])) == 0


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(centers=[[0, 0, 0]], radii=[-1.0]), "radii"),
        (dict(centers=[[0, 0, np.nan]], radii=[1.0]), "centers"),
        (dict(centers=[[0, 0, 0]], radii=[1.0, 2.0]), "radii"),
        (dict(centers=[[0, 0, 0]], radii=[1.0], velocities=[[0, 0]]), "velocities"),
    ],
)
def test_invalid_obstacles(kwargs, message):
    with pytest.raises(ValueError, match=message):
        Obstacles(**kwargs)


def test_geometry_rejects_bad_input():
    with pytest.raises(ValueError, match="plane"):
        plane_sections(np.eye(4)[None], [[0, 0, 0]], [1.0], plane="diagonal")
    with pytest.raises(ValueError, match="pose"):
        plane_sections(np.eye(3)[None], [[0, 0, 0]], [1.0])
    with pytest.raises(ValueError, match="radii"):
        clearance(np.zeros((1, 3)), [[0, 0, 0]], [0.0])
    with pytest.raises(ValueError, match="non-finite"):
        clearance(np.full((1, 3), np.nan), [[0, 0, 0]], [1.0])


def test_the_observations_clearances_and_collisions_are_the_geometrys():
    """The observation's safety (the distances it shares with the obstacle slots, each AUV pair once)
    against clearance() and auv_gaps(), with AUVs close enough to collide with each other."""
    from auv_env.env.core import ObservationContext, observe
    from auv_env.world.obstacles import auv_gaps

    scn = auv_env.load_scenario("multi_obstacle")
    ctx = ObservationContext.from_scenario(scn, 3, 10.0)
    rng = np.random.default_rng(4)
    e, n, k = 64, scn.n_auvs, len(scn.obstacles)
    pose = np.broadcast_to(np.eye(4), (e, n, 4, 4)).copy()
    pose[..., :3, 3] = rng.uniform(-2.0, 2.0, (e, n, 3))
    centers = rng.uniform(-6.0, 6.0, (e, k, 3))
    radii = rng.uniform(0.5, 2.0, (e, k))
    seen = observe(ctx, pose, np.zeros((e, n, 6)), centers, np.zeros((e, k, 3)), radii)
    positions = pose[..., :3, 3]
    least = np.stack([clearance(positions[m], centers[m], radii[m]).min(axis=-1) for m in range(e)])
    assert np.array_equal(seen.clearance, least)
    touching = (auv_gaps(positions, ctx.safety_radius) < 0).any(axis=-1)
    assert np.array_equal(seen.collision, (least < ctx.safety_radius) | touching)
    assert touching.any() and not touching.all() and (least < ctx.safety_radius).any()
