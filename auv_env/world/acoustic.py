"""An acoustic modem channel between the AUVs: TDMA slots, the speed of sound, range-dependent loss,
quantised packets (design section 18).

``[communication]`` in a scenario file; without it the AUVs exchange exact states at every control step
(the paper's assumption). Every key is optional:

| key | unit | default | meaning |
|---|---|---|---|
| ``cycle`` | s | 4.0 | TDMA cycle: every AUV transmits once per cycle |
| ``slot`` | s | ``cycle / N`` | slot length; AUV ``i`` (0-based) transmits at ``m cycle + i slot`` |
| ``sound_speed`` | m/s | 1500 | a packet sent from range ``r`` arrives ``r / sound_speed`` after it ends |
| ``bit_rate`` | bit/s | 0 | the modem's rate: a packet is ``8 packet_bytes / bit_rate`` s on air (0: none) |
| ``max_range`` | m | 200 | beyond it nothing is received; 0: nothing is ever delivered |
| ``near_range`` | m | 20 | within it a packet is lost with ``loss_near`` |
| ``loss_near`` | | 0.1 | loss probability up to ``near_range`` |
| ``loss_far`` | | 0.5 | loss probability at ``max_range`` (linear in range in between) |
| ``bits`` | | 16 | bits per quantised number (pose as position and rotation vector, twist: 12 numbers) |
| ``position_span`` | m | 1000 | positions are quantised on ``[-span, span]``; likewise |
| ``velocity_span`` | m/s | 10 | the linear velocity, |
| ``rate_span`` | rad/s | 2 | the angular velocity (the rotation vector on ``[-pi, pi]``) |
| ``header_bytes`` | B | 4 | sender id and time stamp |
| ``max_packet_bytes`` | B | none | the bit budget: a packet longer than this is a configuration error |
| ``launch_known`` | | true | at ``t = 0`` every AUV knows the others' launch states (the mission plan) |

A packet carries the sender's own estimate of its state at the last control step at or before its slot
(what :mod:`auv_env.world.disturbance`'s sensing noise gives it), quantised, with that step's time as its
stamp. It is usable from the first control step at or after its arrival, ``slot start + 8 packet_bytes /
bit_rate + r / sound_speed`` with ``r`` the sender-receiver distance at the stamp. It is lost with probability

    p(r) = loss_near                                              r <= near_range
    p(r) = loss_near + (loss_far - loss_near) (r - near_range) / (max_range - near_range)   up to max_range
    p(r) = 1                                                      r > max_range

one uniform draw per receiver (from the episode's generator). A receiver keeps, per sender, the newest
packet it has received; the consensus law and the observation read those, with their ages.

Validation keeps one packet per link in flight: the cycle is at least one control step plus the
longest delay, and the slots fit in the cycle with room for the longest packet and flight.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from auv_env.jit import element_kernel, kernel
from auv_env.lie import kernels as lk
from auv_env.tables import TableError, boolean, check_table, integer, number

__all__ = [
    "ChannelArrays",
    "Communication",
    "loss_probability",
    "quantise",
]

#: Largest time (s), range (m), speed or span the table accepts: beyond it the scenario means nothing.
MAX_MAGNITUDE = 1e6
#: Numbers a packet carries: position (3), rotation vector (3), angular and linear velocity (3 + 3).
PACKET_NUMBERS = 12

CHECKS = {
    "cycle": number(0, MAX_MAGNITUDE, low_open=True),
    "slot": number(0, MAX_MAGNITUDE, low_open=True),
    "sound_speed": number(0, MAX_MAGNITUDE, low_open=True),
    "bit_rate": number(0, MAX_MAGNITUDE),
    "max_range": number(0, MAX_MAGNITUDE),
    "near_range": number(0, MAX_MAGNITUDE),
    "loss_near": number(0, 1),
    "loss_far": number(0, 1),
    "bits": integer(2, maximum=52),
    "position_span": number(0, MAX_MAGNITUDE, low_open=True),
    "velocity_span": number(0, MAX_MAGNITUDE, low_open=True),
    "rate_span": number(0, MAX_MAGNITUDE, low_open=True),
    "header_bytes": integer(0, maximum=1 << 16),
    "max_packet_bytes": integer(1, maximum=1 << 16),
    "launch_known": boolean(),
}


class ChannelArrays(NamedTuple):
    """A :class:`Communication` as the compiled step reads it (flat numbers, seconds and metres)."""

    cycle: float
    slot: float
    sound_speed: float
    duration: float  # s a packet takes to send
    max_range: float
    near_range: float
    loss_near: float
    loss_far: float
    quanta: np.ndarray  # (4,) quantum of a position (m), rotation vector (rad), angular rate, velocity
    spans: np.ndarray  # (4,) the quantised intervals' half-widths, likewise


@dataclass(frozen=True)
class Communication:
    """The ``[communication]`` table (see the module docstring); :meth:`from_table` validates it."""

    cycle: float = 4.0
    slot: float | None = None
    sound_speed: float = 1500.0
    bit_rate: float = 0.0
    max_range: float = 200.0
    near_range: float = 20.0
    loss_near: float = 0.1
    loss_far: float = 0.5
    bits: int = 16
    position_span: float = 1000.0
    velocity_span: float = 10.0
    rate_span: float = 2.0
    header_bytes: int = 4
    max_packet_bytes: int | None = None
    launch_known: bool = True

    @classmethod
    def from_table(cls, table: dict, n_auvs: int, control_dt: float) -> Communication:
        """Validate a ``[communication]`` table for ``n_auvs`` AUVs stepped every ``control_dt`` s
        (:class:`~auv_env.tables.TableError` naming the key)."""
        check_table(table, CHECKS, "communication")
        out = cls(**{k: (float(v) if isinstance(v, float) else v) for k, v in table.items()})
        out.check(n_auvs, control_dt)
        return out

    def slot_length(self, n_auvs: int) -> float:
        return self.cycle / n_auvs if self.slot is None else self.slot

    @property
    def packet_bytes(self) -> int:
        """Bytes of one packet: the header and ``PACKET_NUMBERS`` numbers of ``bits`` each."""
        return self.header_bytes + math.ceil(PACKET_NUMBERS * self.bits / 8)

    @property
    def duration(self) -> float:
        """Seconds one packet takes to send (0 without a ``bit_rate``)."""
        return 8 * self.packet_bytes / self.bit_rate if self.bit_rate else 0.0

    @property
    def longest_delay(self) -> float:
        """From a slot's start to the arrival of its packet at ``max_range`` (s)."""
        return self.duration + self.max_range / self.sound_speed

    def check(self, n_auvs: int, control_dt: float) -> None:
        """The table's consistency, as a :class:`~auv_env.tables.TableError` naming the key."""
        if self.near_range > self.max_range and self.max_range > 0:
            raise TableError(
                f"communication.near_range: {self.near_range} m is beyond max_range ({self.max_range} m)",
                key="communication.near_range",
            )
        if self.max_packet_bytes is not None and self.packet_bytes > self.max_packet_bytes:
            raise TableError(
                f"communication.max_packet_bytes: a packet of {PACKET_NUMBERS} numbers of {self.bits} bits "
                f"and {self.header_bytes} header bytes is {self.packet_bytes} B, over the budget of "
                f"{self.max_packet_bytes} B; lower bits",
                key="communication.max_packet_bytes",
            )
        slot = self.slot_length(n_auvs)
        if n_auvs * slot > self.cycle * (1 + 1e-12):
            raise TableError(
                f"communication.slot: {n_auvs} slots of {slot} s do not fit in a cycle of {self.cycle} s",
                key="communication.slot",
            )
        if slot < self.longest_delay:
            raise TableError(
                f"communication.slot: {slot:g} s is shorter than a packet's {self.duration:g} s on air plus "
                f"{self.max_range / self.sound_speed:g} s of flight at max_range; slots would overlap",
                key="communication.slot",
            )
        if self.cycle < control_dt + self.longest_delay:
            raise TableError(
                f"communication.cycle: {self.cycle:g} s is shorter than a control step ({control_dt:g} s) "
                f"plus the longest delay ({self.longest_delay:g} s): a link would hold two packets in flight",
                key="communication.cycle",
            )

    def arrays(self, n_auvs: int) -> ChannelArrays:
        spans = np.array([self.position_span, math.pi, self.rate_span, self.velocity_span])
        return ChannelArrays(
            float(self.cycle),
            float(self.slot_length(n_auvs)),
            float(self.sound_speed),
            float(self.duration),
            float(self.max_range),
            float(self.near_range),
            float(self.loss_near),
            float(self.loss_far),
            spans / (2.0 ** (self.bits - 1) - 1.0),  # 2^b - 1 levels on [-span, span], 0 among them
            spans,
        )

    def loss(self, r) -> np.ndarray:
        """The loss probability at ranges ``r`` (m), the module docstring's curve."""
        a = self.arrays(1)
        return np.vectorize(lambda x: loss_probability(float(x), a))(np.asarray(r, dtype=np.float64))


@element_kernel
def loss_probability(r, ch):
    """A packet's loss probability at range ``r`` (m) on channel ``ch`` (:class:`ChannelArrays`)."""
    if r > ch.max_range or ch.max_range <= 0.0:
        return 1.0
    if r <= ch.near_range or ch.max_range <= ch.near_range:
        return ch.loss_near
    return ch.loss_near + (ch.loss_far - ch.loss_near) * (r - ch.near_range) / (ch.max_range - ch.near_range)


@element_kernel
def _quantised(x, quantum, span):
    """``x`` on the grid of step ``quantum``, saturated at ``+-span``."""
    return min(max(round(x / quantum) * quantum, -span), span)


@element_kernel
def quantise_into(pose, twist, ch, vec, out_pose, out_twist):
    """A packet's content: ``pose (4, 4)`` and ``twist (6,)`` as the receiver reconstructs them from
    their quantised position, rotation vector, angular and linear velocity (``vec (3,)`` scratch)."""
    lk.so3_log_into(pose[0:3, 0:3], vec)
    for j in range(3):
        vec[j] = _quantised(vec[j], ch.quanta[1], ch.spans[1])
    lk.so3_exp_into(vec, out_pose[0:3, 0:3])
    for j in range(3):
        out_pose[j, 3] = _quantised(pose[j, 3], ch.quanta[0], ch.spans[0])
        out_pose[3, j] = 0.0
        out_twist[j] = _quantised(twist[j], ch.quanta[2], ch.spans[2])
        out_twist[3 + j] = _quantised(twist[3 + j], ch.quanta[3], ch.spans[3])
    out_pose[3, 3] = 1.0


@kernel
def _quantise_kernel(pose, twist, ch, out_pose, out_twist):
    vec = np.empty(3)
    for a in range(pose.shape[0]):
        quantise_into(pose[a], twist[a], ch, vec, out_pose[a], out_twist[a])


def quantise(pose, twist, channel: ChannelArrays) -> tuple[np.ndarray, np.ndarray]:
    """What a packet of ``pose (..., 4, 4)`` and ``twist (..., 6)`` delivers (quantised copies)."""
    pose = np.ascontiguousarray(pose, dtype=np.float64)
    twist = np.ascontiguousarray(twist, dtype=np.float64)
    lead = twist.shape[:-1]
    out_pose, out_twist = np.empty(pose.shape), np.empty(twist.shape)
    n = int(np.prod(lead))
    _quantise_kernel(
        pose.reshape(n, 4, 4),
        twist.reshape(n, 6),
        channel,
        out_pose.reshape(n, 4, 4),
        out_twist.reshape(n, 6),
    )
    return out_pose, out_twist


@element_kernel
def slot_in_step(i, t, dt, ch):
    """The start (s) of AUV ``i``'s slot within ``[t, t + dt)``, or -1 if it has none there."""
    offset = i * ch.slot
    start = max(math.ceil((t - offset) / ch.cycle - 1e-9), 0) * ch.cycle + offset
    if start < t + dt - 1e-9:
        return start
    return -1.0


@element_kernel
def uniform_of(z):
    """A uniform draw on ``(0, 1)`` from a standard normal ``z`` (its CDF): the step draws normals."""
    return 0.5 * math.erfc(-z / math.sqrt(2.0))
