"""The paper's controller as a scripted policy: consensus formation + gyroscopic avoidance + virtual twin.

``ConsensusGyroPolicy(scenario)`` maps a :class:`~auv_env.world.state.FleetState` to body wrenches
``(N, 6)`` (``(tau, u)``, N m and N). The law itself is the pure function
:meth:`ConsensusGyroPolicy.act`, ``act(state, memory) -> (wrench, memory)``: the virtual twins and the
hysteresis live in a :class:`ControllerMemory`, which ``act`` never changes (it returns the next one).
Calling the policy is the stateful wrapper for the policy protocol: it acts on its own memory and keeps
the next one, so call it once per control step, in order, after :meth:`reset`; :meth:`peek` gives the
action for a state without advancing anything.

Information: AUV ``i``'s command depends on its own state, the states its neighbours broadcast (their
twins' while those exist) and the obstacles within its detection range; nothing else is read.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from auv_env import lie
from auv_env.dynamics import VehicleParams, rkmk4_step_where
from auv_env.jit import noalloc_kernel
from auv_env.world.acoustic import quantise
from auv_env.world.formation import present_weights
from auv_env.world.knowledge import FleetViews
from auv_env.world.obstacles import (
    INSIDE,
    NO_SECTION,
    PLANES,
    PlaneSection,
    auv_gaps,
    plane_sections_batch,
    relative_velocity_component,
)
from auv_env.world.relative import pair_states_into, pair_table
from auv_env.world.scenario import ControllerConfig, Scenario
from auv_env.world.state import FleetState
from baselines.consensus import (
    ConsensusGains,
    ConsensusOutputs,
    FormationArrays,
    ModelArrays,
    consensus_batch,
    consensus_heard_batch,
    consensus_work,
)
from baselines.gyroscopic import gyro_rate_scalar, inter_agent_direction

__all__ = [
    "ConsensusGyroPolicy",
    "ControllerMemory",
    "GyroOutputs",
    "GyroSettings",
    "gyroscopic_kernel",
    "predictor_policy",
]


class GyroSettings(NamedTuple):
    """The gyroscopic law's settings (design section 7): the avoidance plane's body ``axes (2,)``,
    ``detection_range`` (m), ``v_max`` (m/s), ``min_distance`` (m, the gain's floor on ``|d|``), the
    ``hysteresis`` (m) and ``hysteresis_angle`` (rad) bands, and whether the velocity is taken
    ``relative`` to the obstacle's."""

    axes: np.ndarray
    detection_range: float
    v_max: float
    min_distance: float
    hysteresis: float
    hysteresis_angle: float
    relative: bool


class GyroOutputs(NamedTuple):
    """Per episode and AUV ``(E, N, ...)``: the body acceleration ``acc (E, N, 6)`` (translational part),
    the rate ``w`` (rad/s), the acting obstacle (or -1), and whether any obstacle is within the (widened)
    detection range."""

    acc: np.ndarray
    rate: np.ndarray
    obstacle: np.ndarray
    detected: np.ndarray


@noalloc_kernel
def gyroscopic_kernel(pose, twist, sections, obstacle_velocity, settings, last_rate, last_obstacle, out):
    """Gyroscopic body acceleration of each AUV of each episode from its nearest triggering obstacle
    (design section 7). ``pose (E, N, 4, 4)``, ``twist (E, N, 6)``; ``sections`` a
    :class:`~auv_env.world.obstacles.PlaneSection` of ``(E, N, K, ...)`` arrays; ``obstacle_velocity
    (E, K, 3)``; ``last_rate`` and ``last_obstacle (E, N)`` the previous step's ``w`` and obstacle;
    ``out`` a :class:`GyroOutputs`.

    An AUV that was avoiding keeps a detection range widened by ``hysteresis`` (m) and, against the same
    obstacle, its turning direction and an approach test relaxed by ``hysteresis_angle`` (rad): it turns
    until its velocity points that far away from the obstacle instead of switching off at the first step
    that does not close in (the paper's law chatters there).
    """
    axes, detection_range, v_max, min_distance, hysteresis, hysteresis_angle, relative = settings
    d_plane = sections.d_plane
    distance = sections.distance
    status = sections.status
    a0 = axes[0]
    a1 = axes[1]
    banded = hysteresis > 0.0 or hysteresis_angle > 0.0
    for e in range(pose.shape[0]):
        for i in range(pose.shape[1]):
            was_active = last_rate[e, i] != 0.0
            r_det = detection_range + (hysteresis if was_active else 0.0)
            for j in range(6):
                out.acc[e, i, j] = 0.0
            out.rate[e, i] = 0.0
            out.obstacle[e, i] = -1
            out.detected[e, i] = False
            best = -1
            best_dist = math.inf
            best_q0 = 0.0
            best_q1 = 0.0
            best_d0 = 0.0
            best_d1 = 0.0
            best_margin = 0.0
            for k in range(d_plane.shape[2]):
                if status[e, i, k] == NO_SECTION:
                    continue
                if distance[e, i, k] <= r_det:
                    out.detected[e, i] = True
                if relative:  # velocity relative to the obstacle, in body coordinates
                    q0 = relative_velocity_component(pose[e, i], twist[e, i], obstacle_velocity[e, k], a0)
                    q1 = relative_velocity_component(pose[e, i], twist[e, i], obstacle_velocity[e, k], a1)
                else:
                    q0 = twist[e, i, 3 + a0]
                    q1 = twist[e, i, 3 + a1]
                margin = math.sin(hysteresis_angle) if (was_active and last_obstacle[e, i] == k) else 0.0
                # inside a section circle d points out to its nearest point; the obstacle lies the other way
                flip = -1.0 if status[e, i, k] == INSIDE else 1.0
                d0 = flip * d_plane[e, i, k, 0]
                d1 = flip * d_plane[e, i, k, 1]
                w = gyro_rate_scalar(d0, d1, q0, q1, r_det, v_max, 1.0, margin, min_distance)
                if w != 0.0 and distance[e, i, k] < best_dist:  # triggers, and is the nearest so far
                    best = k
                    best_dist = distance[e, i, k]
                    best_q0 = q0
                    best_q1 = q1
                    best_d0 = d0
                    best_d1 = d1
                    best_margin = margin
            if best >= 0:
                keep = 0.0
                if banded and was_active and last_obstacle[e, i] == best:
                    keep = 1.0 if last_rate[e, i] > 0.0 else -1.0
                w = gyro_rate_scalar(
                    best_d0, best_d1, best_q0, best_q1, r_det, v_max, keep, best_margin, min_distance
                )
                out.rate[e, i] = w
                out.obstacle[e, i] = best
                out.acc[e, i, 3 + a0] = -w * best_q1
                out.acc[e, i, 3 + a1] = w * best_q0


class TwinSettings(NamedTuple):
    """When a virtual twin retires (paper sec. 4.3): the control step ``dt`` (s), the pose (m, rad) and
    twist (rad/s, m/s) tolerances between the AUV and its twin, the ``dwell`` (s) out of detection
    range before it may retire, and the ``timeout`` (s) after which it retires whatever the errors."""

    dt: float
    pose_tolerance: float
    twist_tolerance: float
    dwell: float
    timeout: float


def twin_work() -> tuple:
    """Scratch of :func:`update_twins_kernel`: a system of two (twin, AUV) for the pair kernel."""
    pair_i, pair_j, _ = pair_table(2)
    eye = np.tile(np.eye(4), (2, 1, 1))
    return (
        np.empty((2, 4, 4)), np.zeros((2, 6)), eye, pair_i, pair_j, np.empty((2, 4, 4)), np.empty((2, 6)),
        np.empty((1, 4, 4)), np.empty((1, 6)),
    )  # fmt: skip


@noalloc_kernel
def update_twins_kernel(pose, twist, detected, active, twin_pose, twin_twist, clear_time, settings, work):
    """The twins' life cycle for ``(E, N)`` AUVs, in place: a twin starts where its AUV is when an
    obstacle is detected; once nothing is detected it counts the time clear, and retires when back on
    its AUV (pose error ``|log(g_twin^-1 g)|`` and twist error within the tolerances) after the dwell,
    or at the timeout. ``work`` is :func:`twin_work`."""
    dt, pose_tol, twist_tol, dwell, timeout = settings
    duo_pose, duo_twist, eye, duo_i, duo_j, gt, xit, rel, X = work
    for e in range(pose.shape[0]):
        for i in range(pose.shape[1]):
            if detected[e, i] and not active[e, i]:
                for r in range(4):
                    for c in range(4):
                        twin_pose[e, i, r, c] = pose[e, i, r, c]
                for j in range(6):
                    twin_twist[e, i, j] = twist[e, i, j]
                active[e, i] = True
            if detected[e, i] or not active[e, i]:
                clear_time[e, i] = 0.0
                continue
            clear_time[e, i] += dt
            # log(g_twin^-1 g): the shared pair kernel on the system (twin, AUV) with identity slots
            for r in range(4):
                for c in range(4):
                    duo_pose[0, r, c] = twin_pose[e, i, r, c]
                    duo_pose[1, r, c] = pose[e, i, r, c]
            pair_states_into(duo_pose, duo_twist, eye, eye, duo_i, duo_j, gt, xit, rel, X)
            pose_err = 0.0
            twist_err = 0.0
            for j in range(6):
                pose_err += X[0, j] * X[0, j]
                twist_err += (twist[e, i, j] - twin_twist[e, i, j]) ** 2
            clear = clear_time[e, i] + 1e-9  # whole control steps, summed with round-off
            back = math.sqrt(pose_err) < pose_tol and math.sqrt(twist_err) < twist_tol and clear >= dwell
            if back or clear >= timeout:
                active[e, i] = False
                clear_time[e, i] = 0.0


#: Packets per AUV whose content the controller remembers (:class:`ControllerMemory`'s ``sent_*``): a
#: held packet older than its sender's last 8 carries the sender's own state, not its twin's.
BROADCAST_HISTORY = 8
#: Control steps of its own states each AUV remembers for the ``relative`` predictor: 6.4 s at 0.1 s,
#: a 4 s cycle and a lost packet; an older packet is propagated along its own twist alone.
OWN_HISTORY = 64
#: How a held neighbour state is brought to now (:class:`ConsensusGyroPolicy`'s ``predict``).
PREDICTIONS = (None, "twist", "relative", "model")
#: The ``predictor`` policy's prediction, chosen on validation seeds (docs/acoustic/predictor.md).
PREDICTOR = "model"


class ControllerMemory(NamedTuple):
    """What the controller carries from one control step to the next: arrays over the ``N`` AUVs, with
    a leading episode axis ``E`` in a batch (:meth:`ConsensusGyroPolicy.act_batch`).

    Attributes:
        twin_active: ``(N,)`` whether AUV ``i`` has a virtual twin.
        twin_pose: ``(N, 4, 4)`` the twins' poses (inertial), meaningful where active.
        twin_twist: ``(N, 6)`` the twins' body twists ``(Omega, v)``.
        twin_clear_time: ``(N,)`` seconds since the AUV with a twin was last within detection range of
            an obstacle (0 while it is).
        gyro_rate: ``(N,)`` the gyroscopic rate ``w`` (rad/s) of the last step; its sign and whether it
            was non-zero drive the hysteresis.
        obstacle: ``(N,)`` the obstacle that acted on each AUV at the last step, or -1.
        sent_stamp: ``(N, H)`` under a channel, the stamps (s) of each AUV's last ``H`` packets (NaN:
            none), ring-ordered; with them whether it flew a twin then (``sent_twin``) and the twin's
            state (``sent_pose``, ``sent_twist``): what its packet carried in the paper's design, where
            an AUV's neighbours see its twin.
        own_stamp: ``(N, H_own)`` each AUV's own perceived states over its last ``H_own`` control steps
            (``own_pose``, ``own_twist``; slot ``round(t / dt) mod H_own``), from which the ``relative``
            predictor propagates what it holds of a neighbour with its own motion since the stamp.
        estimate_stamp: ``(N, N)`` under the ``model`` predictor, the stamp (s) of the newest packet
            from which AUV ``i``'s estimate of AUV ``k`` (``estimate_pose``, ``estimate_twist``) was
            corrected (NaN: none yet); the estimates are advanced to each control step by the law
            itself. ``sent_estimate_stamp (N, N, H)``: the times at which ``k`` sent its last ``H``
            packets, with what ``i`` estimated of ``k`` then (``sent_estimate_pose``,
            ``sent_estimate_twist``): the packet, when it arrives, corrects by the difference.
            Without that predictor these arrays have an axis of length 0 after the leading ``N``.
    """

    twin_active: np.ndarray
    twin_pose: np.ndarray
    twin_twist: np.ndarray
    twin_clear_time: np.ndarray
    gyro_rate: np.ndarray
    obstacle: np.ndarray
    sent_stamp: np.ndarray
    sent_twin: np.ndarray
    sent_pose: np.ndarray
    sent_twist: np.ndarray
    own_stamp: np.ndarray
    own_pose: np.ndarray
    own_twist: np.ndarray
    estimate_stamp: np.ndarray
    estimate_pose: np.ndarray
    estimate_twist: np.ndarray
    sent_estimate_stamp: np.ndarray
    sent_estimate_pose: np.ndarray
    sent_estimate_twist: np.ndarray

    @property
    def broadcasts(self) -> tuple:
        """``(sent_stamp, sent_twin, sent_pose, sent_twist)``: what each AUV's packets carried."""
        return tuple(self[6:10])

    @property
    def own_states(self) -> tuple:
        """``(own_stamp, own_pose, own_twist)``: each AUV's own recent states."""
        return tuple(self[10:13])

    @property
    def estimates(self) -> tuple:
        """The ``model`` predictor's six ``estimate_*`` and ``sent_estimate_*`` arrays."""
        return tuple(self[13:])

    @classmethod
    def initial(cls, n: int, episodes: int | None = None, *, estimates: bool = False) -> ControllerMemory:
        """No twins, no avoidance: for ``n`` AUVs, or a batch ``(episodes, n)``. ``estimates``: room
        for the ``model`` predictor's estimates (``(N, N)`` per AUV; else none, and the policy makes
        the room at its first step)."""
        lead = (n,) if episodes is None else (episodes, n)
        ring = lead + (BROADCAST_HISTORY,)
        own = lead + (OWN_HISTORY,)
        table = lead + (n if estimates else 0,)
        sent = table + (BROADCAST_HISTORY,)
        return cls(
            np.zeros(lead, dtype=bool),
            np.broadcast_to(np.eye(4), lead + (4, 4)).copy(),
            np.zeros(lead + (6,)),
            np.zeros(lead),
            np.zeros(lead),
            np.full(lead, -1, dtype=np.int64),
            np.full(ring, np.nan),
            np.zeros(ring, dtype=bool),
            np.broadcast_to(np.eye(4), ring + (4, 4)).copy(),
            np.zeros(ring + (6,)),
            np.full(own, np.nan),
            np.broadcast_to(np.eye(4), own + (4, 4)).copy(),
            np.zeros(own + (6,)),
            np.full(table, np.nan),
            np.broadcast_to(np.eye(4), table + (4, 4)).copy(),
            np.zeros(table + (6,)),
            np.full(sent, np.nan),
            np.broadcast_to(np.eye(4), sent + (4, 4)).copy(),
            np.zeros(sent + (6,)),
        )

    def restarted(self, episodes) -> ControllerMemory:
        """A batch's memory with ``episodes`` back at :meth:`initial` (their episodes restarted)."""
        estimates = self.estimate_stamp.shape[-1] > 0
        fresh = ControllerMemory.initial(self.twin_active.shape[-1], len(episodes), estimates=estimates)
        out = ControllerMemory(*(a.copy() for a in self))
        for a, b in zip(out, fresh, strict=True):
            a[episodes] = b
        return out


class ConsensusGyroPolicy:
    """The paper's reference controller as a policy: ``wrench = policy(state)``.

    Args:
        scenario: gives the formation, the control step, the vehicle's wrench limits, the sensing noise
            levels (a sensor specification the controller may know) and the default controller settings.
        config: controller settings; the scenario's ``[controller]`` by default.
        model: the vehicle model the controller inverts for every AUV; by default each AUV's entry of the
            scenario's ``controller_models`` (the paper's linear model of its vehicle, with any
            ``[disturbance]`` model errors).
        predict: under a channel, how each held neighbour state is brought to now (:data:`PREDICTIONS`):
            ``None`` holds it; ``"twist"`` propagates it along its own twist; ``"relative"`` relative
            to the receiver's own motion since the stamp; ``"model"`` (the ``predictor``'s) flies a
            model of the fleet between packets and corrects it by each packet (design section 18).

    The virtual twin (paper sec. 4.3): created with the AUV's perceived pose and twist when the AUV comes
    within detection range of an obstacle; flown by the consensus law on the controller's model, under
    the vehicle's wrench limits (the twin is what the AUV could do); retired once the AUV is out of
    detection range of every obstacle and back on its twin: ``|log(g_twin^-1 g_i)|`` and ``|xi_i -
    xi_twin|`` below ``twin_pose_tolerance`` and ``twin_twist_tolerance`` plus ``twin_noise_margin``
    times the RMS norm that the scenario's sensing noise gives those errors (the tolerances alone
    without noise), after at least ``twin_dwell`` seconds out of range (noise makes the range test
    flicker at its edge), or, whatever the errors, ``twin_timeout`` seconds after it left the range.

    After each call, :attr:`diagnostics` holds what the controller did: ``twin_active``, ``avoiding``,
    ``gyro_rate`` (rad/s), ``obstacle`` (acting obstacle or -1), ``twin_pose``, ``twin_twist`` (the twins
    the wrench was computed against, before they advance).
    """

    name = "consensus_gyro"
    accepts_views = True  # it can act on each AUV's own view (a channel or a sonar)

    def __init__(
        self,
        scenario: Scenario,
        config: ControllerConfig | None = None,
        model: VehicleParams | None = None,
        *,
        predict: str | None = None,
    ) -> None:
        self.scenario = scenario
        if predict not in PREDICTIONS:
            raise ValueError(f"predict must be one of {PREDICTIONS}, got {predict!r}")
        #: under a channel, how each held neighbour state is brought to now: ``None`` holds it
        #: (zero-order hold); ``"twist"`` propagates it along its own body twist, ``g_k exp(age xi_k)``;
        #: ``"relative"`` propagates the receiver's own stamped state the same way and keeps the
        #: neighbour where that prediction puts it relative to the receiver's actual state now
        #: (design section 18)
        self.predict = predict
        if predict is not None:
            self.name = "predictor" if predict == PREDICTOR else f"predictor_{predict}"
        self.informed = scenario.informed
        n_auvs = scenario.n_auvs
        self._channel = None if scenario.communication is None else scenario.communication.arrays(n_auvs)
        self._heard_vecs = np.empty((6, 6))
        self.config = scenario.controller if config is None else config
        #: each AUV's vehicle model, in AUV order
        self.models = scenario.controller_models if model is None else (model,) * n_auvs
        formation = scenario.formation
        self.n = formation.n
        # writable copies: read-only arrays are another signature of the shared compiled pair states
        self._slots = np.array(formation.slots, dtype=np.float64)
        self._slots_inv = lie.se3_inv(self._slots)
        self._weights = np.array(formation.weights, dtype=np.float64)[None]  # (1, N, N): every episode
        self._axes = np.array(PLANES[self.config.avoidance_plane], dtype=np.int64)
        cfg = self.config
        self._formation = FormationArrays(self._slots, self._slots_inv, self._weights, *pair_table(self.n))
        self._consensus_work = consensus_work(self.n)  # scratch, reused by every call
        self._twin_work = twin_work()
        self._gains = ConsensusGains(float(cfg.k1), float(cfg.k2), float(cfg.bracket_weight))
        self._model = ModelArrays.of(self.models)
        # the twins advance kind by kind of vehicle: its AUVs, its model and its wrench limits
        self._twin_kinds = []
        for v in range(len(scenario.kinds)):
            auvs = scenario.kind_index == v
            first = int(np.flatnonzero(auvs)[0])
            # the vehicle's own (read-only) limits: the signature the precompile helper compiles
            self._twin_kinds.append((auvs, self.models[first], scenario.vehicles[first].saturation))
        self._gyro_settings = GyroSettings(
            self._axes,
            float(cfg.detection_range),
            float(cfg.v_max),
            float(cfg.safety_radius),  # the gain's floor on |d| (binds only in a collision)
            float(cfg.hysteresis),
            float(cfg.hysteresis_angle),
            cfg.obstacle_velocity == "relative",
        )
        noise = scenario.disturbance
        margin = self.config.twin_noise_margin
        #: the twin-retirement tolerances in force (pose: m and rad, twist: rad/s and m/s)
        self.twin_tolerances = (
            self.config.twin_pose_tolerance + margin * math.sqrt(3.0) * noise.position_noise,
            self.config.twin_twist_tolerance
            + margin * math.sqrt(3.0 * (noise.velocity_noise**2 + noise.angular_rate_noise**2)),
        )
        self.reset()

    # ---- the stateful wrapper -------------------------------------------------------------------
    def reset(self, state: FleetState | None = None) -> None:
        """Forget twins and hysteresis; ``state`` is accepted for the policy protocol and unused."""
        self.memory = ControllerMemory.initial(self.n)
        self.diagnostics: dict[str, np.ndarray] = {}

    def __call__(self, state: FleetState, views: FleetViews | None = None) -> np.ndarray:
        """The wrench for ``state``; advances the policy's memory by one control step. Under a channel
        or a sonar, ``views`` is each AUV's own view (a batch of one, as the env gives it)."""
        wrench, self.memory, twins = self._act(state, self.memory, views)
        self.diagnostics = {
            "twin_active": self.memory.twin_active.copy(),
            "avoiding": self.memory.gyro_rate != 0.0,
            "gyro_rate": self.memory.gyro_rate.copy(),
            "obstacle": self.memory.obstacle.copy(),
            "twin_pose": twins[0],
            "twin_twist": twins[1],
        }
        return wrench

    def peek(self, state: FleetState, views: FleetViews | None = None) -> np.ndarray:
        """The wrench the policy would command for ``state`` now, without advancing its memory."""
        return self.act(state, self.memory, views)[0]

    # ---- the law --------------------------------------------------------------------------------
    def act(
        self, state: FleetState, memory: ControllerMemory, views: FleetViews | None = None
    ) -> tuple[np.ndarray, ControllerMemory]:
        """``(wrench (N, 6), next memory)`` for ``state`` (what the AUVs perceive) and ``memory``; pure.
        ``views``: as for :meth:`__call__`."""
        wrench, memory, _ = self._act(state, memory, views)
        return wrench, memory

    def act_batch(
        self, states: FleetState, memory: ControllerMemory, views: FleetViews | None = None
    ) -> tuple[np.ndarray, ControllerMemory]:
        """:meth:`act` for ``E`` episodes at once, bit for bit: ``states`` holds ``(E, ...)`` arrays
        (``pose (E, N, 4, 4)``, ``twist (E, N, 6)``, obstacles ``(E, K, ...)``; ``t`` and ``current``
        unused), ``memory`` a batch from ``ControllerMemory.initial(N, E)``. Returns ``(wrench (E, N,
        6), next memory)``. Every episode shares this policy's scenario settings (formation, gains,
        vehicle); only the states, the obstacles and the memories differ. Under a channel or a sonar,
        ``views`` (:class:`~auv_env.world.knowledge.FleetViews` of the ``E`` episodes) is what each AUV
        knows of the others and of the obstacles; ``states`` then gives only each AUV's own state."""
        obstacles = (states.obstacle_center, states.obstacle_velocity, states.obstacle_radius)
        present = getattr(states, "present", None)
        wrench, memory, _ = self._act_batch(
            states.pose, states.twist, *obstacles, memory, views=views, present=present
        )
        return wrench, memory

    def _act(self, state: FleetState, memory: ControllerMemory, views=None):
        """One episode: a batch of one."""
        pose = np.asarray(state.pose)
        twist = np.asarray(state.twist)
        if pose.shape != (self.n, 4, 4) or twist.shape != (self.n, 6):
            raise ValueError(
                f"{self.name}: expected poses ({self.n}, 4, 4) and twists ({self.n}, 6), got {pose.shape} "
                f"and {twist.shape}"
            )
        one = [
            np.asarray(a)[None]
            for a in (state.obstacle_center, state.obstacle_velocity, state.obstacle_radius)
        ]
        present = getattr(state, "present", None)
        wrench, memory, twins = self._act_batch(
            pose[None],
            twist[None],
            *one,
            ControllerMemory(*(np.asarray(a)[None] for a in memory)),
            twins=True,
            views=views,
            present=None if present is None else np.asarray(present)[None],
        )
        return wrench[0], ControllerMemory(*(a[0] for a in memory)), (twins[0][0], twins[1][0])

    def _act_batch(
        self, pose, twist, centers, velocities, radii, memory: ControllerMemory, twins=False, views=None,
        present=None,
    ):  # fmt: skip
        """``(wrench, next memory, twins)``; ``twins`` (the twins' poses and twists this step, before
        they advance) only if asked for, else None. ``present (E, N)``: the AUVs still in each fleet
        (design section 20; all by default): the law runs over them, its weights renormalised, and an
        AUV that has left gets no wrench and keeps no twin."""
        cfg = self.config
        if self.informed and views is None:
            raise ValueError(
                f"{self.name}: this scenario has a channel or a sonar, so each AUV acts on its own view: "
                "pass views= (the env's perceived_views())"
            )
        pose = np.ascontiguousarray(pose, dtype=np.float64)
        twist = np.ascontiguousarray(twist, dtype=np.float64)
        e, n = pose.shape[:2]
        if pose.shape[1:] != (self.n, 4, 4) or twist.shape != (e, self.n, 6):
            raise ValueError(
                f"{self.name}: expected poses (E, {self.n}, 4, 4) and twists (E, {self.n}, 6), got "
                f"{pose.shape} and {twist.shape}"
            )
        gyro = GyroOutputs(
            np.zeros((e, n, 6)),
            np.zeros((e, n)),
            np.full((e, n), -1, dtype=np.int64),
            np.zeros((e, n), dtype=bool),
        )
        if views is not None and views.neighbour_pose.shape[:2] != (e, n):
            raise ValueError(
                f"{self.name}: views of {views.neighbour_pose.shape[:2]} (episodes, AUVs) for states of "
                f"{(e, n)}"
            )
        if np.shape(radii)[-1]:
            if views is None:
                sec = plane_sections_batch(pose, centers, radii, cfg.avoidance_plane)
            else:  # each AUV's sonar: its own spheres, where it sees them
                sec = self._seen_sections(pose, views, radii)
            gyroscopic_kernel(
                pose,
                twist,
                sec,
                np.ascontiguousarray(velocities, dtype=np.float64),
                self._gyro_settings,
                memory.gyro_rate,
                memory.obstacle,
                gyro,
            )
        extra, rate = gyro.acc, gyro.rate
        if cfg.inter_agent_avoidance and views is not None:
            raise ValueError(
                f"{self.name}: inter_agent_avoidance reads every AUV's state, which a channel does not give; "
                "turn it off under a [communication] channel or a [sonar]"
            )
        if cfg.inter_agent_avoidance:
            a0, a1 = 3 + self._axes[0], 3 + self._axes[1]
            for k in range(e):
                agent_rate = self._inter_agent_rates(pose[k], twist[k])
                rate[k] = rate[k] + agent_rate
                extra[k, :, a0] -= agent_rate * twist[k, :, a1]
                extra[k, :, a1] += agent_rate * twist[k, :, a0]
        formation = self._formation
        gone = None
        if present is not None and not np.all(present):
            present = np.asarray(present, dtype=bool)
            gone = ~present
            formation = formation._replace(weights=present_weights(self._weights[0], present))
        twin_active = memory.twin_active.copy()
        if gone is not None:
            twin_active[gone] = False
        twin_pose = memory.twin_pose.copy()
        twin_twist = memory.twin_twist.copy()
        clear_time = memory.twin_clear_time.copy()
        if cfg.virtual_twin:
            self._update_twins(pose, twist, gyro.detected, twin_active, twin_pose, twin_twist, clear_time)
        out = ConsensusOutputs(np.empty((e, n, 6)), np.zeros((e, n, 6)))
        history, own, estimates = memory.broadcasts, memory.own_states, memory.estimates
        if views is None:
            consensus_batch(
                pose,
                twist,
                twin_active,
                twin_pose,
                twin_twist,
                formation,
                self._gains,
                extra,
                self._model,
                self._consensus_work,
                out,
            )
        else:
            history = self._broadcast(views, twin_active, twin_pose, twin_twist, history)
            own = self._remember_own(views.t, pose, twist, own)
            rep_pose, rep_twist, known, estimates = self._representatives(
                views, history, own, pose, twist, estimates
            )
            consensus_heard_batch(
                pose, twist, twin_active, twin_pose, twin_twist, rep_pose, rep_twist, known, formation,
                self._gains, extra, self._model, self._heard_vecs, out,
            )  # fmt: skip
            if self.predict == "model":  # before the twins advance: the table is of this step
                estimates = self._advance_estimates(
                    estimates, known, pose, twist, twin_active, twin_pose, twin_twist, formation
                )
        if gone is not None:  # an AUV that has left: no wrench, no twin
            out.wrench[gone] = 0.0
            twin_active[gone] = False
        twins = (twin_pose.copy(), twin_twist.copy()) if twins else None
        if twin_active.any():  # the twins live in the controller: advance them on its models
            scn = self.scenario  # at each vehicle's limits
            for auvs, model, limit in self._twin_kinds:
                active = twin_active & auvs
                if active.any():
                    rkmk4_step_where(
                        active, twin_pose, twin_twist, out.twin_wrench, model, scn.physics_dt,
                        substeps=scn.substeps, limit=limit,
                    )  # fmt: skip
        memory = ControllerMemory(
            twin_active, twin_pose, twin_twist, clear_time, rate, gyro.obstacle, *history, *own, *estimates
        )
        return out.wrench, memory, twins

    # ---- each AUV's own view (a channel or a sonar: design section 18) ---------------------------
    def _seen_sections(self, pose, views, radii) -> PlaneSection:
        """Each AUV's plane sections of the spheres its sonar sees, where it sees them (``(E, N, K,
        ...)``; an unseen sphere has no section)."""
        e, n = pose.shape[:2]
        k = views.obstacle_center.shape[2]
        sec = plane_sections_batch(
            pose.reshape(e * n, 1, 4, 4), views.obstacle_center.reshape(e * n, k, 3),
            np.repeat(np.asarray(radii, dtype=np.float64), n, axis=0), self.config.avoidance_plane,
        )  # fmt: skip
        sec = PlaneSection(*(a.reshape((e, n) + a.shape[2:]) for a in sec))
        sec.status[~views.obstacle_seen] = NO_SECTION
        sec.distance[~views.obstacle_seen] = np.inf
        return sec

    def _broadcast(self, views, twin_active, twin_pose, twin_twist, history):
        """Remember what each AUV that sent at this step sent: its twin, if it flies one (the state
        its neighbours must see), as the channel quantises it."""
        stamp, is_twin, ring_pose, ring_twist = (a.copy() for a in history)
        senders = np.argwhere(views.sent)
        if len(senders):
            ep, k = senders[:, 0], senders[:, 1]
            # the oldest entry of each sender's ring (NaN first) takes the new packet
            slot = np.argmin(np.nan_to_num(stamp[ep, k], nan=-np.inf), axis=-1)
            stamp[ep, k, slot] = views.t[ep]
            is_twin[ep, k, slot] = twin_active[ep, k]
            content = (twin_pose[ep, k], twin_twist[ep, k])
            if self._channel is not None:
                content = quantise(*content, self._channel)
            ring_pose[ep, k, slot], ring_twist[ep, k, slot] = content
        return stamp, is_twin, ring_pose, ring_twist

    def _remember_own(self, t, pose, twist, own):
        """Each AUV's own perceived state at ``t (E,)`` into its ring (the ``relative`` predictor's)."""
        if self.predict != "relative":
            return own
        stamp, ring_pose, ring_twist = (a.copy() for a in own)
        slot = np.rint(np.asarray(t) / self.scenario.control_dt).astype(np.int64) % stamp.shape[-1]
        ep = np.arange(len(slot))
        stamp[ep, :, slot[ep]] = np.asarray(t)[:, None]
        ring_pose[ep, :, slot[ep]] = pose
        ring_twist[ep, :, slot[ep]] = twist
        return stamp, ring_pose, ring_twist

    def _representatives(self, views, history, own, pose_now, twist_now, estimates):
        """``(pose (E, N, N, 4, 4), twist, known (E, N, N), estimates)``: how AUV ``i`` represents
        neighbour ``k``: its held packet, with the sender's twin in place of the sender where it flew
        one at the packet's stamp, then brought to now as ``predict`` says (``pose_now``,
        ``twist_now``: each AUV's own perceived state now; ``estimates``: the ``model`` predictor's,
        returned reset where a new packet arrived)."""
        stamp, is_twin, ring_pose, ring_twist = history
        pose = views.neighbour_pose.copy()
        twist = views.neighbour_twist.copy()
        held = views.neighbour_stamp
        known = ~np.isnan(held)
        # sender k's remembered packet with the held stamp, for each receiver i: (E, N_i, N_k, H)
        match = (stamp[:, None, :, :] == held[:, :, :, None]) & is_twin[:, None, :, :]
        found = match.any(axis=-1) & known
        if found.any():
            ep, i, k = np.nonzero(found)
            h = np.argmax(match[ep, i, k], axis=-1)
            pose[ep, i, k] = ring_pose[ep, k, h]
            twist[ep, i, k] = ring_twist[ep, k, h]
        if self.predict == "model":
            pose, twist, estimates = self._reset_estimates(views, held, known, pose, twist, estimates)
        elif self.predict is not None:
            age = np.where(known, views.t[:, None, None] - held, 0.0)
            moving = known & (age > 0)
            if moving.any():
                step = lie.se3_exp(age[moving][:, None] * twist[moving])
                if self.predict == "relative":
                    self._relative(pose, twist, moving, age, held, step, own, pose_now, twist_now)
                else:
                    pose[moving] = pose[moving] @ step
        contiguous = (np.ascontiguousarray(a) for a in (pose, twist, known))
        return (*contiguous, estimates)

    def _reset_estimates(self, views, held, known, pose, twist, estimates):
        """The ``model`` prediction's use of a packet, stamped ``s``: where AUV ``i`` holds a packet
        of ``k`` newer than the last one its estimate of ``k`` took in, the estimate is corrected by
        the difference between the packet and what ``i`` estimated of ``k`` at ``s`` (position in
        the inertial frame, attitude and twist in the body frame): an estimate that was right stays
        right, however long the packet took. A first packet (no estimate at ``s``) starts the
        estimate, brought to now along its own twist. Then the estimate of each AUV that sends now is
        remembered with the stamp its packet carries. Returns the representatives (the estimates where
        a packet is held) and the estimates."""
        t = views.t
        e, n = known.shape[:2]
        if estimates[0].shape[-1] != n:  # a memory made without room for the estimates: none yet
            estimates = ControllerMemory.initial(n, e, estimates=True).estimates
        stamp, est_pose, est_twist, sent_stamp, sent_pose, sent_twist = (a.copy() for a in estimates)
        fresh = known & ~(held == stamp)  # NaN never equals: a first packet is fresh
        if fresh.any():
            ep, i, k = np.nonzero(fresh)
            then = sent_stamp[ep, i, k] == held[ep, i, k][:, None]  # (F, H)
            had = then.any(axis=-1)
            h = np.argmax(then, axis=-1)
            got_pose, got_twist = pose[ep, i, k], twist[ep, i, k]
            new_pose = est_pose[ep, i, k]
            new_twist = est_twist[ep, i, k]
            was_pose, was_twist = sent_pose[ep, i, k, h], sent_twist[ep, i, k, h]
            new_pose[:, :3, 3] += got_pose[:, :3, 3] - was_pose[:, :3, 3]
            was_inv = np.swapaxes(was_pose[:, :3, :3], -1, -2)
            new_pose[:, :3, :3] = new_pose[:, :3, :3] @ was_inv @ got_pose[:, :3, :3]
            new_twist += got_twist - was_twist
            if not had.all():  # a first packet
                first = ~had
                age = np.maximum(t[ep[first]] - held[ep, i, k][first], 0.0)
                new_pose[first] = got_pose[first] @ lie.se3_exp(age[:, None] * got_twist[first])
                new_twist[first] = got_twist[first]
            est_pose[ep, i, k], est_twist[ep, i, k] = new_pose, new_twist
            stamp[ep, i, k] = held[ep, i, k]
        # what each receiver estimates of each sender as it sends (the estimate is of now)
        record = views.sent[:, None, :] & ~np.isnan(stamp) & ~np.eye(n, dtype=bool)
        if record.any():
            ep, i, k = np.nonzero(record)
            slot = np.argmin(np.nan_to_num(sent_stamp[ep, i, k], nan=-np.inf), axis=-1)
            sent_stamp[ep, i, k, slot] = t[ep]
            sent_pose[ep, i, k, slot] = est_pose[ep, i, k]
            sent_twist[ep, i, k, slot] = est_twist[ep, i, k]
        pose = np.where(known[..., None, None], est_pose, pose)
        twist = np.where(known[..., None], est_twist, twist)
        return pose, twist, (stamp, est_pose, est_twist, sent_stamp, sent_pose, sent_twist)

    def _advance_estimates(
        self, estimates, known, pose, twist, twin_active, twin_pose, twin_twist, formation
    ):  # fmt: skip
        """The ``model`` prediction between packets: AUV ``i`` advances its estimate of every
        neighbour ``k`` it has heard by one control step, as ``k`` would fly under the law if it saw
        the fleet as ``i`` does (its estimates, and ``i`` itself as its neighbours see it: its twin
        while it flies one), on the controller's model of ``k``'s vehicle at its wrench limits. In the
        paper's design a packet of an avoiding AUV carries its twin, which flies the law without
        avoidance: the model then predicts it exactly, but for the sensing noise, the quantisation and
        the water's disturbances, which the next packet corrects."""
        est_pose, est_twist = estimates[1:3]
        e, n = known.shape[:2]
        me = np.arange(n)
        table_pose = est_pose.copy()  # (E, N_i, N, 4, 4): the fleet as AUV i sees it
        table_twist = est_twist.copy()
        table_pose[:, me, me] = np.where(twin_active[..., None, None], twin_pose, pose)
        table_twist[:, me, me] = np.where(twin_active[..., None], twin_twist, twist)
        table_known = known.copy()
        table_known[:, me, me] = True
        # one fleet per (episode, receiver): the batch kernel of the law over E * N fleets
        flat_pose = table_pose.reshape(e * n, n, 4, 4)
        flat_twist = table_twist.reshape(e * n, n, 6)
        seen_pose = np.ascontiguousarray(np.broadcast_to(flat_pose[:, None], (e * n, n, n, 4, 4)))
        seen_twist = np.ascontiguousarray(np.broadcast_to(flat_twist[:, None], (e * n, n, n, 6)))
        seen_known = np.ascontiguousarray(np.broadcast_to(table_known.reshape(e * n, 1, n), (e * n, n, n)))
        weights = formation.weights
        if weights.shape[0] > 1:  # per episode (AUVs that left): per (episode, receiver)
            weights = np.ascontiguousarray(np.repeat(weights, n, axis=0))
        no_twins = np.zeros((e * n, n), dtype=bool)
        out = ConsensusOutputs(np.empty((e * n, n, 6)), np.zeros((e * n, n, 6)))
        consensus_heard_batch(
            flat_pose, flat_twist, no_twins, flat_pose, flat_twist, seen_pose, seen_twist, seen_known,
            formation._replace(weights=weights), self._gains, np.zeros((e * n, n, 6)), self._model,
            self._heard_vecs, out,
        )  # fmt: skip
        advance = (table_known & ~np.eye(n, dtype=bool)).reshape(e * n, n)
        scn = self.scenario
        for auvs, model, limit in self._twin_kinds:
            mask = advance & auvs[None]
            if mask.any():
                rkmk4_step_where(
                    mask, flat_pose, flat_twist, out.wrench, model, scn.physics_dt, substeps=scn.substeps,
                    limit=limit,
                )  # fmt: skip
        return (estimates[0], table_pose, table_twist, *estimates[3:])

    def _relative(self, pose, twist, moving, age, held, step, own, pose_now, twist_now) -> None:
        """The ``relative`` prediction, in place on the ``moving`` entries of ``pose`` and ``twist``:
        ``g_k = g_i(t) (g_i(s) exp(age xi_i(s)))^-1 g_k(s) exp(age xi_k(s))`` and ``xi_k = xi_k(s) +
        xi_i(t) - xi_i(s)``, with ``s`` the stamp and ``(g_i(s), xi_i(s))`` the receiver's own state
        then: what the fleet did together since the stamp (a common acceleration, a turn) the receiver
        has felt itself, so it cancels; only the neighbour's motion relative to it is extrapolated. The
        twists' change is added in body frames as it is (an approximation for AUVs of about one attitude,
        as a formation flies).
        Where the receiver's own state at ``s`` is no longer remembered, the ``twist`` prediction."""
        stamp, ring_pose, ring_twist = own
        ep, i, k = np.nonzero(moving)
        slot = np.rint(held[ep, i, k] / self.scenario.control_dt).astype(np.int64) % stamp.shape[-1]
        mine = stamp[ep, i, slot] == held[ep, i, k]
        g_k = pose[ep, i, k] @ step
        if mine.any():
            m = np.flatnonzero(mine)
            e_m, i_m, s_m = ep[m], i[m], slot[m]
            own_then = ring_pose[e_m, i_m, s_m]
            own_predicted = own_then @ lie.se3_exp(age[e_m, i_m, k[m]][:, None] * ring_twist[e_m, i_m, s_m])
            g_k[m] = pose_now[e_m, i_m] @ lie.se3_inv(own_predicted) @ g_k[m]
            twist[e_m, i_m, k[m]] += twist_now[e_m, i_m] - ring_twist[e_m, i_m, s_m]
        pose[ep, i, k] = g_k

    # ---- the virtual twin (paper sec. 4.3) ------------------------------------------------------
    def _update_twins(self, pose, twist, detected, active, twin_pose, twin_twist, clear_time) -> None:
        """Create a twin on detection; retire it once clear of obstacles and back on the twin (within
        the noise-aware tolerances), or ``twin_timeout`` s after clearing. Updates the arrays (``(E, N,
        ...)``) in place, in one compiled call (:func:`update_twins_kernel`)."""
        pose_tol, twist_tol = self.twin_tolerances
        settings = TwinSettings(
            self.scenario.control_dt, pose_tol, twist_tol, self.config.twin_dwell, self.config.twin_timeout
        )
        update_twins_kernel(
            pose, twist, detected, active, twin_pose, twin_twist, clear_time, settings, self._twin_work
        )

    # ---- inter-agent avoidance (paper sec. 4.2, off by default) ---------------------------------
    def _inter_agent_rates(self, pose: np.ndarray, twist: np.ndarray) -> np.ndarray:
        """``w`` of each AUV from the mean position and velocity of the AUVs within detection range."""
        cfg = self.config
        a0, a1 = self._axes[0], self._axes[1]
        x = pose[:, :3, 3]
        v_world = np.einsum("nij,nj->ni", pose[:, :3, :3], twist[:, 3:])
        gap = auv_gaps(x, cfg.safety_radius)  # between safety spheres, the env's collision test
        rates = np.zeros(self.n)
        for i in range(self.n):
            near = gap[i] <= cfg.detection_range
            if not near.any():
                continue
            R_t = pose[i, :3, :3].T
            q21 = R_t @ (x[near].mean(axis=0) - x[i])
            v2 = R_t @ v_world[near].mean(axis=0)
            v1 = twist[i, 3:]
            f = inter_agent_direction(q21[a0], q21[a1], v1[a0], v1[a1], v2[a0], v2[a1])
            rates[i] = f * math.pi * cfg.v_max / max(gap[i][near].min(), cfg.safety_radius)  # bounded
        return rates


def predictor_policy(scenario: Scenario) -> ConsensusGyroPolicy:
    """The ``predictor`` policy: the reference on each neighbour's newest packet brought to now by the
    prediction chosen on validation seeds (:data:`PREDICTOR`; design section 18); the reference itself
    without a channel."""
    return ConsensusGyroPolicy(scenario, predict=PREDICTOR)
