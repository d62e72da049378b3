"""A state estimator in front of the reference controller: what a control engineer tries first against
sensing noise.

:class:`KalmanStateFilter` filters what each AUV perceives (design section 9's sensing model: Gaussian
noise on the inertial position, the body linear velocity and the body angular rate; the attitude is
exact) with two steady-state Kalman filters per axis:

* position and inertial linear velocity, a constant-velocity model driven by white acceleration noise
  of spectral density ``acceleration_noise`` (m^2/s^3), both measured (the velocity is the perceived
  body velocity rotated by the exact attitude);
* attitude and body angular rate, the same constant-rate model driven by ``angular_acceleration_noise``
  (rad^2/s^3): the rate is measured, and so is the attitude, exactly. The rotation between two
  perceived attitudes is a second, noise-free view of the rate; it is what makes the estimate good.
  The formation law turns a rate error into a velocity error through the lever arm to each neighbour
  (0.005 rad/s at 14 m is 0.07 m/s), so the rate matters more than the position.

Steady-state gains (alpha-beta filters, per axis) come from
the discrete algebraic Riccati equation (``scipy.linalg.solve_discrete_are``): the noise levels are
constant, so the time-varying Kalman gains settle within a few steps and nothing is lost by using the
limit from the first step. The filter runs over any leading batch axes, so the same code serves one
episode and a batch (the residual's base policy).

:class:`FilteredPolicy` is the reference (or any policy taking a :class:`~auv_env.world.state.FleetState`)
acting on the filtered state.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_discrete_are

from auv_env import lie
from auv_env.checks import is_real
from auv_env.world.state import FleetState

__all__ = ["FilterMemory", "FilteredPolicy", "KalmanStateFilter"]

#: The motion models' process noise (m^2/s^3, rad^2/s^3), chosen on validation seeds by ``auv-env
#: study select-filter`` (its table: docs/study/filter_selection.md).
ACCELERATION_NOISE = 1.0
ANGULAR_ACCELERATION_NOISE = 1e-5


class FilterMemory(NamedTuple):
    """The filter's estimates, arrays with leading axes ``lead`` (``(N,)`` or ``(E, N)``).

    Attributes:
        position: ``lead + (3,)`` inertial position estimate (m).
        velocity: ``lead + (3,)`` inertial linear velocity estimate (m/s).
        angular_rate: ``lead + (3,)`` body angular rate estimate (rad/s).
        rotation: ``lead + (3, 3)`` the last perceived attitude.
        started: ``lead`` whether the AUV has been measured once (the first measurement initialises it).
    """

    position: np.ndarray
    velocity: np.ndarray
    angular_rate: np.ndarray
    rotation: np.ndarray
    started: np.ndarray

    @classmethod
    def initial(cls, lead: tuple[int, ...]) -> FilterMemory:
        zeros = np.zeros(lead + (3,))
        eye = np.broadcast_to(np.eye(3), lead + (3, 3)).copy()
        return cls(zeros, zeros.copy(), zeros.copy(), eye, np.zeros(lead, bool))

    def restarted(self, episodes) -> FilterMemory:
        """A batch's memory with the rows ``episodes`` forgotten (their episodes restarted)."""
        out = FilterMemory(*(a.copy() for a in self))
        out.started[episodes] = False
        return out


def _steady_gain(transition, observe, process, measurement) -> np.ndarray:
    """The steady-state Kalman gain ``K = P H^T (H P H^T + R)^-1`` for the prior covariance ``P`` of
    the discrete algebraic Riccati equation."""
    prior = solve_discrete_are(transition.T, observe.T, process, measurement)
    innovation = observe @ prior @ observe.T + measurement
    return prior @ observe.T @ np.linalg.inv(innovation)


class KalmanStateFilter:
    """Steady-state Kalman filtering of perceived AUV states (see the module docstring).

    Args:
        dt: control step (s), the time between two measurements.
        position_noise, velocity_noise, angular_rate_noise: the sensors' standard deviations (m, m/s,
            rad/s): the scenario's ``[disturbance]`` values, a sensor specification.
        acceleration_noise, angular_acceleration_noise: the motion models' process noise densities
            (:data:`ACCELERATION_NOISE`, :data:`ANGULAR_ACCELERATION_NOISE` by default).
    """

    def __init__(
        self,
        dt: float,
        position_noise: float,
        velocity_noise: float,
        angular_rate_noise: float,
        *,
        acceleration_noise: float = ACCELERATION_NOISE,
        angular_acceleration_noise: float = ANGULAR_ACCELERATION_NOISE,
    ) -> None:
        for name, value in (("dt", dt), ("acceleration_noise", acceleration_noise),
                            ("angular_acceleration_noise", angular_acceleration_noise)):  # fmt: skip
            if not (is_real(value) and value > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
        for name, value in (("position_noise", position_noise), ("velocity_noise", velocity_noise),
                            ("angular_rate_noise", angular_rate_noise)):  # fmt: skip
            if not (is_real(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        self.dt = float(dt)
        self.noise = (float(position_noise), float(velocity_noise), float(angular_rate_noise))
        #: exact sensors: the filter hands the state through untouched
        self.passthrough = not any(self.noise)
        self.process = (float(acceleration_noise), float(angular_acceleration_noise))
        tiny = 1e-12  # an exact sensor: a gain of 1 on it, without a singular Riccati equation
        q, q_w = self.process
        transition = np.array([[1.0, dt], [0.0, 1.0]])
        white_acceleration = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        sensors = np.diag([max(position_noise**2, tiny), max(velocity_noise**2, tiny)])
        #: ``(2, 2)`` gain of (position, velocity) on their two innovations
        self.translation_gain = _steady_gain(transition, np.eye(2), white_acceleration, sensors)
        white_angular_acceleration = q_w * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
        gyro = np.diag([tiny, max(angular_rate_noise**2, tiny)])  # the attitude is exact
        #: ``(2, 2)`` gain of (attitude, angular rate) on their two innovations
        self.rotation_gain = _steady_gain(transition, np.eye(2), white_angular_acceleration, gyro)

    @classmethod
    def for_scenario(cls, scenario, **process) -> KalmanStateFilter:
        """The filter of a scenario's sensors and control step."""
        d = scenario.disturbance
        return cls(scenario.control_dt, d.position_noise, d.velocity_noise, d.angular_rate_noise, **process)

    def step(self, pose: np.ndarray, twist: np.ndarray, memory: FilterMemory):
        """``(filtered pose, filtered twist, next memory)`` for perceived ``pose (..., 4, 4)`` and body
        ``twist (..., 6)`` (``(Omega, v)``); pure, any leading axes matching ``memory``'s."""
        pose = np.asarray(pose, dtype=np.float64)
        twist = np.asarray(twist, dtype=np.float64)
        if self.passthrough:
            return pose, twist, memory
        rotation = pose[..., :3, :3]
        measured_x = pose[..., :3, 3]
        measured_v = np.einsum("...ij,...j->...i", rotation, twist[..., 3:])
        measured_w = twist[..., :3]
        # predict one control step ahead (constant velocity, constant rate)
        prior_x = memory.position + self.dt * memory.velocity
        prior_v = memory.velocity
        prior_w = memory.angular_rate
        k = self.translation_gain
        dx, dv = measured_x - prior_x, measured_v - prior_v
        x = prior_x + k[0, 0] * dx + k[0, 1] * dv
        v = prior_v + k[1, 0] * dx + k[1, 1] * dv
        # the body-frame rotation since the last attitude against the one the rate predicts
        turned = lie.so3_log(np.einsum("...ji,...jk->...ik", memory.rotation, rotation))
        k = self.rotation_gain
        dtheta, dw = turned - self.dt * prior_w, measured_w - prior_w
        w = prior_w + k[1, 0] * dtheta + k[1, 1] * dw
        fresh = ~memory.started[..., None]
        x = np.where(fresh, measured_x, x)
        v = np.where(fresh, measured_v, v)
        w = np.where(fresh, measured_w, w)
        out_pose = pose.copy()
        out_pose[..., :3, 3] = x
        out_twist = np.concatenate([w, np.einsum("...ji,...j->...i", rotation, v)], axis=-1)
        return out_pose, out_twist, FilterMemory(x, v, w, rotation.copy(), np.ones_like(memory.started))

    def filter_state(self, state: FleetState, memory: FilterMemory) -> tuple[FleetState, FilterMemory]:
        """A :class:`FleetState` (one episode or a batch) with its AUVs' states filtered."""
        pose, twist, memory = self.step(state.pose, state.twist, memory)
        return state._replace(pose=pose, twist=twist), memory


class FilteredPolicy:
    """``policy`` acting on the :class:`KalmanStateFilter` estimate of what the AUVs perceive.

    Keeps the policy protocol of the reference (``policy(state) -> wrench``, ``reset()``, ``name``) and
    its batched form (``act_batch(states, (policy memory, filter memory))``).
    """

    def __init__(self, policy, state_filter: KalmanStateFilter) -> None:
        self.policy = policy
        self.filter = state_filter
        self.name = f"{policy.name}+kalman"
        self.reset()

    def reset(self, state: FleetState | None = None) -> None:
        self.policy.reset(state)
        self.filter_memory = FilterMemory.initial((self.policy.n,))

    def __call__(self, state: FleetState) -> np.ndarray:
        filtered, self.filter_memory = self.filter.filter_state(state, self.filter_memory)
        return self.policy(filtered)

    def act_batch(self, states: FleetState, memory, views=None):
        """``(wrench (E, N, 6), (policy memory, filter memory))`` for a batch of episodes; under a channel
        or a sonar each AUV filters its own state and acts on its ``views`` of the others."""
        policy_memory, filter_memory = memory
        filtered, filter_memory = self.filter.filter_state(states, filter_memory)
        if views is None:
            wrench, policy_memory = self.policy.act_batch(filtered, policy_memory)
        else:
            wrench, policy_memory = self.policy.act_batch(filtered, policy_memory, views)
        return wrench, (policy_memory, filter_memory)
