"""What each AUV knows: the newest packet it holds from every other AUV (:mod:`auv_env.world.acoustic`)
and the obstacles its sonar sees (:mod:`auv_env.world.sonar`), per episode (design section 18).

:class:`Knowledge` holds the arrays the compiled step updates in place; :func:`inform_episode` is its
one update, called at the end of every control step (and at reset) with the time ``t`` of the new
state: deliver the packets that have arrived by ``t``; let every AUV whose slot starts in ``[t, t +
dt)`` send its state at ``t`` (one loss draw per receiver); deliver again (a packet of zero delay is
usable at once); then the sonar. :class:`FleetViews` is the copy a scripted policy reads.

Without a channel (sonar only) each AUV knows the others' own estimates at every step, as today;
without a sonar it knows every obstacle exactly.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from auv_env.jit import element_kernel, kernel, noalloc_kernel
from auv_env.world.acoustic import Communication, loss_probability, quantise_into, slot_in_step, uniform_of
from auv_env.world.sonar import SONAR_DRAWS, Sonar, sonar_into

__all__ = ["FleetViews", "InformSettings", "Knowledge", "channel_draws", "inform_episode", "launch_episode"]


class InformSettings(NamedTuple):
    """The channel's and the sonar's settings, flat (as ``numba.prange`` loops take them): the fields
    of :class:`~auv_env.world.acoustic.ChannelArrays` and :class:`~auv_env.world.sonar.SonarArrays`, and
    where their draws start in a step's row of standard normals."""

    informed: bool  # a channel or a sonar: the observation and the controller read Knowledge
    comms: bool
    launch_known: bool
    cycle: float
    slot: float
    sound_speed: float
    duration: float
    max_range: float
    near_range: float
    loss_near: float
    loss_far: float
    quanta: np.ndarray
    spans: np.ndarray
    sonar: bool
    half_angle: float
    range: float
    range_noise: float
    bearing_noise: float
    cos_half: float
    sin_half: float
    channel_start: int  # first of the step's N (N - 1) channel draws
    sonar_start: int  # first of its 3 N K sonar draws

    @classmethod
    def of(cls, communication, sonar, n_auvs: int, first_draw: int) -> InformSettings:
        """From a scenario's ``communication`` and ``sonar`` (either may be ``None``); the step's own
        draws start at ``first_draw``."""
        ch = (communication or Communication()).arrays(n_auvs)
        so = (sonar or Sonar()).arrays()
        n_channel = channel_draws(n_auvs) if communication is not None else 0
        return cls(
            communication is not None or sonar is not None, communication is not None,
            communication is None or communication.launch_known, *ch, sonar is not None, *so, first_draw,
            first_draw + n_channel,
        )  # fmt: skip

    def draws(self, n_auvs: int, n_obstacles: int) -> int:
        """Standard normals a step draws per episode for the channel and the sonar."""
        return (channel_draws(n_auvs) if self.comms else 0) + (
            SONAR_DRAWS * n_auvs * n_obstacles if self.sonar else 0
        )


def channel_draws(n_auvs: int) -> int:
    """Loss draws per step: one per ordered pair (receiver ``i``, sender ``k``), drawn every step."""
    return n_auvs * (n_auvs - 1)


class Knowledge(NamedTuple):
    """Per episode ``E``, receiver ``i`` and sender ``k`` (``(E, N, N, ...)``; the diagonal unused) or
    AUV ``i`` and obstacle ``j``: what ``i`` knows.

    Attributes:
        pose, twist: the state in ``i``'s newest packet from ``k`` (inertial pose, body twist).
        stamp: that state's time (s); NaN while ``i`` has never heard of ``k``.
        pending_pose, pending_twist, pending_stamp: a packet from ``k`` on its way to ``i``.
        arrival: when it arrives (s); inf when none is in flight.
        sent: ``(E, N)`` whether AUV ``k`` sent at the last update (its slot began in ``[t, t + dt)``).
        obstacle_center: ``(E, N, K, 3)`` where ``i``'s sonar puts sphere ``j``'s centre (m).
        obstacle_seen: ``(E, N, K)`` whether it sees it now.
    """

    pose: np.ndarray
    twist: np.ndarray
    stamp: np.ndarray
    pending_pose: np.ndarray
    pending_twist: np.ndarray
    pending_stamp: np.ndarray
    arrival: np.ndarray
    sent: np.ndarray
    obstacle_center: np.ndarray
    obstacle_seen: np.ndarray

    @classmethod
    def empty(cls, e: int, n: int, k: int) -> Knowledge:
        """Tables for ``e`` episodes of ``n`` AUVs and ``k`` spheres (``n = k = 0``: none, for a batch
        without a channel or a sonar)."""
        return cls(
            np.broadcast_to(np.eye(4), (e, n, n, 4, 4)).copy(), np.zeros((e, n, n, 6)),
            np.full((e, n, n), np.nan), np.broadcast_to(np.eye(4), (e, n, n, 4, 4)).copy(),
            np.zeros((e, n, n, 6)), np.full((e, n, n), np.nan), np.full((e, n, n), np.inf),
            np.zeros((e, n), dtype=np.bool_), np.zeros((e, n, k, 3)), np.zeros((e, n, k), dtype=np.bool_),
        )  # fmt: skip


class FleetViews(NamedTuple):
    """Each AUV's own view of the fleet and the obstacles, for ``E`` episodes (copies of a batch's
    :class:`Knowledge`): what a scripted policy must act on under a channel or a sonar.

    Attributes:
        t: ``(E,)`` the time of the views (s).
        neighbour_pose: ``(E, N, N, 4, 4)``, row ``i`` column ``k``: what ``i`` holds of ``k``.
        neighbour_twist: ``(E, N, N, 6)``.
        neighbour_stamp: ``(E, N, N)`` the held state's time; NaN if never heard.
        sent: ``(E, N)`` which AUVs sent their state (at ``t``) in the last update.
        obstacle_center: ``(E, N, K, 3)`` each AUV's sonar estimate of each centre (m).
        obstacle_seen: ``(E, N, K)`` whether that AUV sees that sphere.
    """

    t: np.ndarray
    neighbour_pose: np.ndarray
    neighbour_twist: np.ndarray
    neighbour_stamp: np.ndarray
    sent: np.ndarray
    obstacle_center: np.ndarray
    obstacle_seen: np.ndarray

    @property
    def age(self) -> np.ndarray:
        """``(E, N, N)`` seconds since each held state (NaN if never heard)."""
        return self.t[:, None, None] - self.neighbour_stamp

    def episodes(self, idx) -> FleetViews:
        """The views of episodes ``idx`` only."""
        return FleetViews(*(a[idx] for a in self))


@element_kernel
def _deliver(e, t, know):
    """Packets that have arrived by ``t`` replace what their receivers hold (newest stamp wins)."""
    n = know.stamp.shape[1]
    for i in range(n):
        for k in range(n):
            if know.arrival[e, i, k] <= t + 1e-9:
                held = know.stamp[e, i, k]
                if math.isnan(held) or know.pending_stamp[e, i, k] >= held:
                    for r in range(4):
                        for c in range(4):
                            know.pose[e, i, k, r, c] = know.pending_pose[e, i, k, r, c]
                    for j in range(6):
                        know.twist[e, i, k, j] = know.pending_twist[e, i, k, j]
                    know.stamp[e, i, k] = know.pending_stamp[e, i, k]
                know.arrival[e, i, k] = math.inf


@element_kernel
def _distance(pose, i, k):
    d0 = pose[i, 0, 3] - pose[k, 0, 3]
    d1 = pose[i, 1, 3] - pose[k, 1, 3]
    d2 = pose[i, 2, 3] - pose[k, 2, 3]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@noalloc_kernel  # called, not inlined: compiled once, not into each of the step's kernels
def inform_episode(e, t, dt, true_pose, own_pose, own_twist, centers, radii, normals, cfg, know, scratch):
    """Episode ``e``'s update at time ``t`` (see the module docstring). ``true_pose (N, 4, 4)`` gives
    ranges and the sonar's geometry; ``own_pose``, ``own_twist (N, ...)`` what each AUV perceives of
    itself (its packets' content); ``centers (K, 3)``, ``radii (K,)`` the true spheres; ``normals`` the
    episode's row of the step's standard normals (``cfg.channel_start``, ``cfg.sonar_start``);
    ``scratch``: ``(vec (3,), pose (4, 4), twist (6,))``."""
    n = own_pose.shape[0]
    vec, q_pose, q_twist = scratch
    if cfg.comms:
        _deliver(e, t, know)
        for k in range(n):
            start = slot_in_step(k, t, dt, cfg)
            know.sent[e, k] = start >= 0.0
            if start < 0.0:
                continue
            quantise_into(own_pose[k], own_twist[k], cfg, vec, q_pose, q_twist)
            for i in range(n):
                if i == k:
                    continue
                r = _distance(true_pose, i, k)
                u = uniform_of(normals[cfg.channel_start + i * (n - 1) + (k if k < i else k - 1)])
                loss = loss_probability(r, cfg)
                if loss >= 1.0 or u < loss:  # (a draw rounds to 1.0 once in 1e16: beyond range stays lost)
                    continue
                for a in range(4):
                    for b in range(4):
                        know.pending_pose[e, i, k, a, b] = q_pose[a, b]
                for j in range(6):
                    know.pending_twist[e, i, k, j] = q_twist[j]
                know.pending_stamp[e, i, k] = t
                know.arrival[e, i, k] = start + cfg.duration + r / cfg.sound_speed
        _deliver(e, t, know)
    else:  # a sonar alone: every AUV knows the others' own estimates now
        for i in range(n):
            for k in range(n):
                for a in range(4):
                    for b in range(4):
                        know.pose[e, i, k, a, b] = own_pose[k, a, b]
                for j in range(6):
                    know.twist[e, i, k, j] = own_twist[k, j]
                know.stamp[e, i, k] = t
            know.sent[e, i] = True
    m = centers.shape[0]
    for i in range(n):
        for j in range(m):
            if cfg.sonar:
                first = cfg.sonar_start + SONAR_DRAWS * (i * m + j)
                know.obstacle_seen[e, i, j] = sonar_into(
                    true_pose[i], centers[j], radii[j], normals[first : first + SONAR_DRAWS], cfg,
                    know.obstacle_center[e, i, j],
                )  # fmt: skip
            else:
                know.obstacle_seen[e, i, j] = True
                for c in range(3):
                    know.obstacle_center[e, i, j, c] = centers[j, c]


@element_kernel
def launch_episode(e, launch_pose, launch_twist, cfg, know):
    """Episode ``e`` at ``t = 0``, before its first :func:`inform_episode`: nothing in flight; every AUV
    holds the others' launch states (stamped 0) if ``cfg.launch_known``, else knows none of them (its
    own entry, the diagonal, is never filled)."""
    n = launch_pose.shape[0]
    for i in range(n):
        for k in range(n):
            know.arrival[e, i, k] = math.inf
            know.pending_stamp[e, i, k] = math.nan
            know.stamp[e, i, k] = 0.0 if (cfg.launch_known and i != k) else math.nan  # self: unused
            for a in range(4):
                for b in range(4):
                    know.pose[e, i, k, a, b] = launch_pose[k, a, b]
            for j in range(6):
                know.twist[e, i, k, j] = launch_twist[k, j]


@kernel
def inform_reset(
    episodes, t, dt, true_pose, true_twist, own_pose, own_twist, centers, radii, normals, cfg, know
):
    """:func:`launch_episode` (from the true launch states) then :func:`inform_episode` for the (just
    reset) ``episodes``; arrays ``(E, ...)`` but ``normals (len(episodes), draws)``."""
    scratch = (np.empty(3), np.empty((4, 4)), np.empty(6))
    for j in range(episodes.shape[0]):
        e = episodes[j]
        launch_episode(e, true_pose[e], true_twist[e], cfg, know)
        inform_episode(
            e, t[e], dt, true_pose[e], own_pose[e], own_twist[e], centers[e], radii[e], normals[j], cfg, know,
            scratch,
        )  # fmt: skip
