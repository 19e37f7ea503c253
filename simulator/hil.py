"""The HIL link, simulator side: sensors out, motor commands in, in lockstep with the autopilot (PX4-style).

One UDP socket bound on 127.0.0.1 (4560+N). Each control period at simulated time ``t`` the simulator sends
one *set* of datagrams, one MAVLink 2 message each, all with ``time_usec = t``::

    HIL_SENSOR (fields_updated 0x1FFF)  [HIL_GPS, at 10 Hz]  HIL_STATE_QUATERNION  ODOMETRY

ODOMETRY, the autopilot's ground-truth state source, always comes last: an autopilot that has read the
ODOMETRY of ``t`` has the whole set. With ``batch_set`` the set travels as one datagram of concatenated
frames (legal MAVLink over UDP, one syscall and one wake-up of the autopilot instead of three or four, and a
set is then lost whole or not at all); the fast SIL set-ups use it.
In lockstep the simulator then waits for ``HIL_ACTUATOR_CONTROLS`` with the same ``time_usec`` (``flags``
bit 0 = lockstep), applies ``controls[0..3]`` (motors 1..4, fraction of ``v_max``; all 0 unless ``mode`` has
the armed bit), integrates one control period and sends the next set.

States of the link:

- *waiting* (default, ``wait_for_autopilot``): the world is paused at t = 0 until the first valid MAVLink
  datagram arrives; its sender becomes the peer. Starting paused keeps an airborne start from falling while
  the autopilot boots.
- *free-run* (PX4-like, the default after waiting): sets are sent to the peer (once known) and the plant
  advances with motors off, paced at ``speed`` (real time when speed is 0, so that the autopilot can join),
  until the first actuator message with the lockstep flag. An autopilot that answers without the flag is
  flown without lockstep: its latest controls are applied.
- *hold-start* (``hold_start``, ``--hold-start``): instead of free-running, time stays at t = 0 and the first
  set is re-sent every ``resend_timeout_s`` until the autopilot answers it, so that the flight starts in
  lockstep at exactly t = 0 whatever the load — what a SIL flight that must equal the in-process closed loop
  (same seed, same flight) needs. It implies waiting for the autopilot.
- *lockstep*: exactly one control period per answered set. No answer within ``resend_timeout_s`` (wall): the
  same set (same bytes, same ``time_usec``) is sent again and counted. Answers whose ``time_usec`` is not the
  pending one are stale: ignored and counted (an autopilot answering a resent set twice produces one). No
  answer at all for ``lost_timeout_s`` — or for :data:`PORT_CLOSED_LOST_S` once the kernel reports the
  autopilot's port closed (ICMP port unreachable: the process is gone, not just slow) — "autopilot lost",
  then exit (``on_lost="exit"``, the default, so that the launcher or a supervisor sees it) or back to
  free-run (``on_lost="freerun"``).

Datagrams that are not MAVLink (or fail their CRC) are counted as bad and ignored; other MAVLink messages
(HEARTBEAT, COMMAND_LONG, ...) only serve to learn the peer. The simulator never sends HEARTBEAT: it must not
look like a vehicle. It speaks as system 1+N, component ``MAV_COMP_ID_IMU`` (200), as PX4's Gazebo plugin.

Hot path (one exchange every control period, ~10 000 a wall second at 40× real time): the plant writes its
truth into a float64 vector (:meth:`~simulator.scenario.Plant.truth_into`), one jitted call
(:func:`simulator.hil_frames.pack_set`) computes the IMU sample from it and writes the frames HIL_SENSOR,
HIL_STATE_QUATERNION and ODOMETRY into a byte buffer, byte-identical to pymavlink's codec; HIL_GPS (10 Hz) is
packed in Python (:class:`~quadsil_common.fastmav.FramePacker`). The answer is decoded with a precompiled
struct and its CRC checked (:func:`fast_answer`); anything unusual goes through pymavlink as before. While the
autopilot answers fast, the wait polls (:data:`SPIN_S`); work that can wait (the next block of IMU noise,
telemetry) is done after the set is sent, while the autopilot computes. Timing counters per phase (physics,
sensors, encoding, send, wait for the answer, decode, pacing) and, when paced, the drift of simulated time
against wall time are kept in :class:`HilStats`.
Telemetry leaves through an optional ``publish(topic, record)`` callable (``quadsil_common.telemetry``),
decimated on simulated time; it must not block.
"""

from __future__ import annotations

import enum
import math
import os
import select
import socket
import struct
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from quadsil_common.fastmav import FRAME_OVERHEAD, HEADER_LEN_V2, MAGIC_V2, FramePacker, crc16
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink, new_codec
from quadsil_common.ports import LOCALHOST
from simulator.dynamics import TRUTH_LEN, TV_EULER, TV_SPECIFIC_FORCE, TV_VOLTS
from simulator.hil_frames import SET_BUF_LEN, pack_set
from simulator.pacing import Pacer
from simulator.scenario import truth_of
from simulator.sensors import GPS_NOISE_DRAWS, NOISE_DRAWS, SensorModel, gps_step

SIM_COMPONENT_ID = mavlink.MAV_COMP_ID_IMU  # 200, not an autopilot (as PX4-SITL_gazebo's mavlink_interface)
LOCKSTEP_MARKER = "lockstep established"  # printed once; the launcher waits for this text
USEC_PER_S = 1_000_000
_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_MSG_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ACTUATORS_LEN = mavlink.MAVLink_hil_actuator_controls_message.unpacker.size  # 81-byte payload
_ACTUATORS_CRC_EXTRA = bytes((mavlink.MAVLink_hil_actuator_controls_message.crc_extra,))
_ACTUATORS_HEAD = struct.Struct("<QQ4f")  # wire order: time_usec, flags, controls[0..3] (..15), mode (byte 80)
PORT_CLOSED_LOST_S = 0.5  # the autopilot's port refuses datagrams this long: it is gone, do not wait longer
# While the autopilot answers within this (wall) time, the simulator waits for the next answer by polling
# (yielding the CPU to anything runnable) instead of sleeping in the kernel. Measured on the 2-core VM: code
# that ran after a ~60 µs sleep is ~1.7x slower than the same code after a busy wait (a halted vCPU comes
# back cold), and a sleeping receiver costs the sender a wake-up; the pair ran 9–12x real time sleeping,
# 21–25x polling. Only while the answers come that fast (unpaced lockstep): a paced, slow or absent peer
# costs no CPU. QUADSIL_SPIN_US sets the budget (0: never poll), for machines shared with other work.
SPIN_S = float(os.environ.get("QUADSIL_SPIN_US", "500")) * 1e-6
_now = time.perf_counter  # spin deadlines: wall time, whatever clock the stats use
# Linux reports ICMP "port unreachable" on an unconnected UDP socket only with IP_RECVERR (in.h: 11), as an
# error queue entry naming the destination: that is how a dead autopilot (its port closed) is told apart
# from a slow one. Elsewhere the lost timeout alone applies.
_IP_RECVERR = getattr(socket, "IP_RECVERR", 11)
_MSG_ERRQUEUE = getattr(socket, "MSG_ERRQUEUE", 0)
_yield = getattr(os, "sched_yield", lambda: None)

__all__ = [
    "LOCKSTEP_MARKER", "Answer", "ExitStatus", "FramePacker", "HilConfig", "HilSimulator", "HilStats", "Mode",
    "decode_datagram", "fast_answer", "motor_cmd_from", "open_hil_socket",
]


class Answer(NamedTuple):
    """What the loop needs of one HIL_ACTUATOR_CONTROLS (field names as the message's)."""

    time_usec: int
    flags: int
    mode: int
    controls: tuple  # motors 1..4
    src_system: int

    @classmethod
    def of(cls, msg) -> Answer:
        return cls(msg.time_usec, msg.flags, msg.mode, tuple(msg.controls[:4]), msg.get_srcSystem())


def fast_answer(data: bytes) -> Answer | None:
    """The datagram as one unsigned MAVLink 2 HIL_ACTUATOR_CONTROLS with a valid CRC (the autopilot's usual
    answer), without pymavlink's parser; None for anything else (then pymavlink parses it)."""
    n = len(data)
    if (
        n < FRAME_OVERHEAD
        or data[0] != MAGIC_V2
        or n != FRAME_OVERHEAD + data[1]
        or data[2] != 0  # incompat flags: signed frames go through pymavlink
        or data[7] != _MSG_ACTUATORS
        or data[8] != 0
        or data[9] != 0
        or data[1] > _ACTUATORS_LEN
    ):
        return None
    if crc16(data[1 : n - 2] + _ACTUATORS_CRC_EXTRA) != data[n - 2] | (data[n - 1] << 8):
        return None
    payload = data[HEADER_LEN_V2 : n - 2]
    payload += bytes(_ACTUATORS_LEN - len(payload))  # MAVLink 2 trailing-zero truncation
    t, flags, c0, c1, c2, c3 = _ACTUATORS_HEAD.unpack_from(payload)
    return Answer(t, flags, payload[80], (c0, c1, c2, c3), data[5])


class ExitStatus(enum.Enum):
    """Why :meth:`HilSimulator.run` returned, with the process exit code."""

    DURATION_REACHED = "duration reached"
    STOPPED = "stopped"  # SIGINT/SIGTERM or stop(): a clean, requested stop
    AUTOPILOT_LOST = "autopilot lost"

    @property
    def exit_code(self) -> int:
        return 3 if self is ExitStatus.AUTOPILOT_LOST else 0


class Mode(enum.Enum):
    WAITING = "waiting for the autopilot"
    FREE_RUN = "free-running"
    LOCKSTEP = "lockstep"


@dataclass(frozen=True)
class HilConfig:
    """Link and loop settings (the CLI's options)."""

    sysid: int = 1
    compid: int = SIM_COMPONENT_ID
    control_rate_hz: float = 250.0
    speed: float = 1.0  # 0 = as fast as possible, k = k× real time
    resend_timeout_s: float = 0.02
    lost_timeout_s: float = 5.0
    on_lost: str = "exit"  # "exit" or "freerun"
    duration_s: float | None = None  # simulated seconds, then stop
    wait_for_autopilot: bool = True
    gps_rate_hz: float = 10.0
    publish_rate_hz: float = 50.0  # simulated-time rate of the 'state' and 'motors' records; 0 = off
    batch_set: bool = False  # the whole set in one datagram (one sendto; the peer must parse every message)
    hold_start: bool = False  # hold t = 0, re-sending the first set, until the first answer (implies waiting)
    record: bool = False  # keep every step's state and command (HilSimulator.recording)
    origin: Origin = Origin()

    def __post_init__(self):
        period_us = USEC_PER_S / self.control_rate_hz if self.control_rate_hz > 0 else 0
        if not (period_us >= 1 and abs(period_us - round(period_us)) < 1e-6):
            raise ValueError(f"control rate {self.control_rate_hz} Hz must give a whole number of µs")
        if not (self.speed >= 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a finite number >= 0, got {self.speed!r}")
        if not self.resend_timeout_s > 0 or not self.lost_timeout_s > 0:
            raise ValueError("resend and lost timeouts must be > 0")
        if self.on_lost not in ("exit", "freerun"):
            raise ValueError(f"on_lost must be 'exit' or 'freerun', got {self.on_lost!r}")
        if not self.gps_rate_hz > 0:
            raise ValueError(f"GPS rate must be > 0, got {self.gps_rate_hz!r}")

    @property
    def period_usec(self) -> int:
        return round(USEC_PER_S / self.control_rate_hz)


@dataclass
class HilStats:
    """Counters and wall-time totals of one run (the summary line and the benchmarks read them)."""

    lockstep_steps: int = 0  # control periods advanced on an answered set
    free_run_steps: int = 0  # periods advanced without waiting (before lockstep, or a non-lockstep peer)
    sets_sent: int = 0
    resends: int = 0
    stale: int = 0  # actuator messages with a time_usec other than the pending one
    bad_packets: int = 0  # datagrams (or trailing bytes) that are not valid MAVLink
    other_messages: int = 0  # valid MAVLink that is not HIL_ACTUATOR_CONTROLS
    send_errors: int = 0
    lost: int = 0
    publish_errors: int = 0
    physics_s: float = 0.0  # plant.advance + plant.truth_into
    # The IMU model runs inside the jitted set encoder, so it counts as encode time; sensors_s is the sensor
    # work outside it: GPS fixes (10 Hz) and the IMU noise block refills (done after the send, off the
    # critical path).
    sensors_s: float = 0.0
    encode_s: float = 0.0  # IMU sample + packing of the set (one jitted call), HIL_GPS frame, datagrams
    send_s: float = 0.0  # sendto of the set (and resends)
    wait_s: float = 0.0  # waiting for the answer (lockstep) / polling (free-run), socket calls included
    decode_s: float = 0.0  # decoding received datagrams
    pace_s: float = 0.0  # sleeping until the next deadline
    wall_start_s: float = 0.0
    wall_end_s: float = 0.0
    sim_start_usec: int = 0
    sim_end_usec: int = 0
    lockstep_since_usec: int | None = None
    jitter_s: dict = field(default_factory=dict)  # wake-up lateness since the last mode change
    period_err_s: dict = field(default_factory=dict)  # |control period − nominal| of the paced wake-ups
    pace_slips: int = 0  # times the pacing fell > 0.25 s behind and re-anchored
    drift_max_s: float = 0.0  # paced lockstep: max |wall − simulated/speed| since lockstep, re-anchors included
    drift_end_s: float = 0.0  # the same at the end

    @property
    def steps(self) -> int:
        return self.lockstep_steps + self.free_run_steps

    @property
    def sim_s(self) -> float:
        return (self.sim_end_usec - self.sim_start_usec) / USEC_PER_S

    @property
    def wall_s(self) -> float:
        return self.wall_end_s - self.wall_start_s

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else 0.0

    def per_step_us(self) -> dict[str, float]:
        """Mean µs per control period of each phase."""
        n = max(self.steps, 1)
        phases = ("physics", "sensors", "encode", "send", "wait", "decode", "pace")
        return {k: getattr(self, f"{k}_s") / n * 1e6 for k in phases}

    def as_dict(self, status: ExitStatus | None = None) -> dict:
        """Machine-readable figures (``--stats-json``): counters, totals, per-step µs, pacing."""
        d = {k: v for k, v in self.__dict__.items() if not isinstance(v, dict)}
        d.update(
            status=None if status is None else status.name.lower(),
            steps=self.steps,
            sim_s=self.sim_s,
            wall_s=self.wall_s,
            real_time_factor=self.real_time_factor,
            per_step_us=self.per_step_us(),
            exchange_us=self.wall_s / self.steps * 1e6 if self.steps else 0.0,
            jitter_s=dict(self.jitter_s),
            period_err_s=dict(self.period_err_s),
        )
        return d

    def summary(self, status: ExitStatus, t_sim_s: float) -> str:
        parts = [
            f"{status.value} at t={t_sim_s:.3f} s",
            f"wall {self.wall_s:.2f} s",
            f"real-time factor {self.real_time_factor:.2f}",
            f"lockstep steps {self.lockstep_steps}",
            f"free-run steps {self.free_run_steps}",
            f"resends {self.resends}",
            f"stale {self.stale}",
            f"bad packets {self.bad_packets}",
        ]
        if self.pace_slips:
            parts.append(f"pace slips {self.pace_slips}")
        if self.jitter_s.get("count"):
            j = self.jitter_s
            parts.append(f"jitter p99 {j['p99'] * 1e3:.3f} ms max {j['max'] * 1e3:.3f} ms")
            parts.append(f"drift max {self.drift_max_s * 1e3:.3f} ms")
        return ", ".join(parts)


def open_hil_socket(port: int) -> socket.socket:
    """The simulator's HIL socket, bound on 127.0.0.1:``port`` (OSError with the port if taken)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((LOCALHOST, port))
    except OSError as e:
        sock.close()
        raise OSError(e.errno, f"cannot bind udp {LOCALHOST}:{port}: {e.strerror}") from None
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    _report_port_errors(sock)
    return sock


def _report_port_errors(sock: socket.socket) -> None:
    if sys.platform.startswith("linux") and _MSG_ERRQUEUE:
        try:
            sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
        except OSError:
            pass


def decode_datagram(codec, data: bytes) -> tuple[list, int]:
    """(valid MAVLink messages, count of bad pieces) of one datagram; never raises.

    A datagram is parsed on its own: a truncated frame is bad and does not leak into the next datagram.
    """
    bad = 0
    try:
        msgs = codec.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - pymavlink raises many kinds on hostile input; a bad packet is not fatal
        msgs = []
        bad = 1
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]
    bad += len(msgs) - len(good)
    if codec.buf_len() > 0:  # an incomplete frame left in the parser
        bad += 1
    codec.buf = bytearray()
    codec.buf_index = 0
    codec.expected_length = mavlink.HEADER_LEN_V1 + 2
    return good, bad


def motor_cmd_from(msg) -> np.ndarray:
    """motors 1..4 command 0..1 of a HIL_ACTUATOR_CONTROLS: 0 unless armed; NaN → 0; clipped to [0, 1]."""
    if not msg.mode & _ARMED:
        return np.zeros(4)
    c = msg.controls
    return np.array([min(v, 1.0) if v > 0.0 else 0.0 for v in (c[0], c[1], c[2], c[3])])  # NaN > 0 is False


class HilSimulator:
    """The simulator process's loop: a plant, its sensors and the HIL socket.

    ``plant``: a :class:`simulator.scenario.Plant` (``time_usec``, ``advance(cmd, duration_s)``,
    ``truth_into(vector)``, ``x``, ``landed``, ``touchdown_speed_m_s``, ``crashed``).
    ``clock`` (wall, s) and ``sleep`` are injectable; ``publish(topic, record)`` is the telemetry hook;
    ``log(line)`` prints status lines.
    """

    def __init__(
        self,
        plant,
        sensors: SensorModel,
        sock: socket.socket,
        config: HilConfig,
        publish: Callable[[str, dict], object] | None = None,
        log: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ):
        self.plant = plant
        self.sensors = sensors
        self.sock = sock
        sock.setblocking(False)  # waits are select() calls, so that a poll needs no mode switch
        _report_port_errors(sock)
        self._poller = select.poll()  # for polling without taking the socket's queue lock (see _recv_datagram)
        self._poller.register(sock, select.POLLIN)
        self.cfg = config
        self.publish = publish
        self.log = log or (lambda line: print(f"quadsil-sim: {line}", flush=True))
        self.clock = clock
        self.stats = HilStats()
        waiting = config.wait_for_autopilot or config.hold_start
        self.mode = Mode.WAITING if waiting else Mode.FREE_RUN
        self.peer: tuple[str, int] | None = None
        self.tx = new_codec(config.sysid, config.compid)
        self.rx = new_codec(config.sysid, config.compid)
        self.period_usec = config.period_usec
        self.period_s = self.period_usec / USEC_PER_S
        self.gps_period_usec = round(USEC_PER_S / config.gps_rate_hz)
        self.gps_s = self.gps_period_usec / USEC_PER_S
        rate = config.publish_rate_hz
        self.publish_period_usec = round(USEC_PER_S / rate) if rate > 0 else 0
        self.pacer = Pacer(self.period_s, self._free_run_speed(), clock=clock, sleep=sleep)
        self._stop_reason: str | None = None
        self._free_cmd = np.zeros(4)  # in free-run: zero, or a non-lockstep autopilot's latest controls
        self._zero_cmd = np.zeros(4)
        self._set: list[bytes] = []
        self._step = 0
        self._next_gps_usec = 0
        self._next_publish_usec = 0
        self._warned_no_lockstep = False
        self._established = False  # lockstep established at least once (the marker line was printed)
        self._refused_since: float | None = None  # wall time the peer's port was first reported closed
        self._drift_anchor: tuple[float, int] | None = None  # (wall s, time_usec) when paced lockstep began
        self._spin_s = 0.0  # poll this long before sleeping on the socket (see SPIN_S)
        self._rec_t: list[int] = []
        self._rec_x: list[bytes] = []
        self._rec_cmd: list[bytes] = []
        self._build_messages()

    # -- control ------------------------------------------------------------------------------------------

    def stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to end after the current step (safe from a signal handler)."""
        self._stop_reason = reason

    @property
    def stop_reason(self) -> str | None:
        return self._stop_reason

    def _free_run_speed(self) -> float:
        return self.cfg.speed if self.cfg.speed > 0 else 1.0

    def _enter(self, mode: Mode) -> None:
        self.mode = mode
        speed = self.cfg.speed if mode is Mode.LOCKSTEP else self._free_run_speed()
        self.pacer.set_speed(speed, self._step)
        self.pacer.reset_jitter()  # the statistics describe the current mode (lockstep, normally)
        self._drift_anchor = None

    def recording(self) -> dict[str, np.ndarray]:
        """With ``record``: per control step the set's ``time_usec``, the plant state ``x`` (float64[17],
        docs/contracts.md) at that time, and the motor command applied over the following period."""
        n = len(self._rec_cmd)
        return {
            "time_usec": np.array(self._rec_t[:n], dtype=np.int64),
            "x": np.frombuffer(b"".join(self._rec_x[:n]), dtype=np.float64).reshape(n, -1),
            "motor_cmd_01": np.frombuffer(b"".join(self._rec_cmd), dtype=np.float64).reshape(n, 4),
        }

    # -- messages -----------------------------------------------------------------------------------------

    def _build_messages(self) -> None:
        """The buffers of the jitted set encoder; a packer for HIL_GPS (Python path, 10 Hz)."""
        tx = self.tx
        self._p_gps = FramePacker(mavlink.MAVLink_hil_gps_message, tx)
        self._ids = (tx.srcSystem, tx.srcComponent)
        self._tv = np.zeros(TRUTH_LEN)  # the plant's truth vector at the set's time (dynamics.truth_into)
        self._buf = np.zeros(SET_BUF_LEN, dtype=np.uint8)  # HIL_SENSOR, HIL_STATE_QUATERNION, ODOMETRY frames
        self._origin = np.array(self.cfg.origin, dtype=np.float64)  # lat_deg, lon_deg, alt_amsl_m
        # Load (or compile) the jitted kernels now rather than on the first set, inside the timed loop: on
        # copies and zero noise, so that no model state and no random number is used.
        sm = self.sensors
        pack_set(
            self._buf, self._tv, sm.imu_state.copy(), np.zeros((1, NOISE_DRAWS)), 0, self.period_s, self._origin,
            0, 0, 0, *self._ids,
        )
        gps_step(self.gps_s, sm.gps_state.copy(), np.zeros(GPS_NOISE_DRAWS), self._tv, sm.gps_out.copy())

    def _make_set(self, tr) -> list[bytes]:
        """The set of a :class:`~simulator.scenario.Truth` (the loop itself packs the plant's truth vector)."""
        tv = self._tv
        tv[0:3] = tr.p_ned_m
        tv[3:6] = tr.v_ned_m_s
        tv[6:10] = tr.q_wxyz
        tv[10:13] = tr.omega_frd_rad_s
        tv[13:17] = tr.rotor_rad_s
        tv[TV_EULER : TV_EULER + 3] = tr.euler_rad
        tv[TV_SPECIFIC_FORCE : TV_SPECIFIC_FORCE + 3] = tr.specific_force_frd_m_s2
        tv[TV_VOLTS : TV_VOLTS + 4] = tr.motor_voltage_v
        return self._pack_set(tr.time_usec)

    def _pack_set(self, t_usec: int) -> list[bytes]:
        """Sensor models and frames of the set at ``t_usec`` from the truth vector ``self._tv``."""
        clock = self.clock
        st = self.stats
        sm = self.sensors
        tv = self._tv
        buf = self._buf
        tx = self.tx
        seq = tx.seq
        sysid, compid = self._ids
        if t_usec < self._next_gps_usec:
            c0 = clock()
            # One seq per frame in send order: HIL_SENSOR, HIL_STATE_QUATERNION, ODOMETRY.
            e1, e2, n = pack_set(
                buf, tv, sm.imu_state, sm.noise_block, sm.take_noise_row(), self.period_s, self._origin, t_usec,
                seq, 0, sysid, compid,
            )
            tx.seq = (seq + 3) & 0xFF
            if self.cfg.batch_set:
                out = [buf[:n].tobytes()]
            else:
                out = [buf[:e1].tobytes(), buf[e1:e2].tobytes(), buf[e2:n].tobytes()]
            st.encode_s += clock() - c0
            return out
        c0 = clock()
        fix, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, sats = sm.gps_fix(self.gps_s, tv).tolist()
        self._next_gps_usec += self.gps_period_usec
        if self._next_gps_usec <= t_usec:  # after a jump in time: no burst of GPS fixes
            self._next_gps_usec = t_usec + self.gps_period_usec
        c1 = clock()
        # HIL_SENSOR seq, HIL_GPS seq + 1, HIL_STATE_QUATERNION, ODOMETRY.
        e1, e2, n = pack_set(
            buf, tv, sm.imu_state, sm.noise_block, sm.take_noise_row(), self.period_s, self._origin, t_usec,
            seq, 1, sysid, compid,
        )
        tx.seq = (seq + 1) & 0xFF
        gps_frame = self._p_gps.pack(  # values in wire order (pymavlink's ordered_fieldnames)
            t_usec, lat, lon, alt, eph, epv, vel, vn, ve, vd, cog, fix, sats, 0, 0,  # id, yaw (0 = no heading)
        )
        tx.seq = (seq + 4) & 0xFF
        if self.cfg.batch_set:
            out = [buf[:e1].tobytes() + gps_frame + buf[e1:n].tobytes()]
        else:
            out = [buf[:e1].tobytes(), gps_frame, buf[e1:e2].tobytes(), buf[e2:n].tobytes()]
        st.sensors_s += c1 - c0
        st.encode_s += clock() - c1
        return out

    def _send_set(self) -> None:
        c0 = self.clock()
        sock, peer = self.sock, self.peer
        for buf in self._set:
            try:
                sock.sendto(buf, peer)
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send: the peer is gone
                self.stats.send_errors += 1
                self._port_closed()
            except OSError:
                self.stats.send_errors += 1
        self.stats.send_s += self.clock() - c0

    # -- receiving ----------------------------------------------------------------------------------------

    def _port_closed(self) -> None:
        """The kernel reported a datagram refused (ICMP port unreachable): if it was the autopilot's, note
        since when its port is closed."""
        if self._drain_port_errors() and self._refused_since is None:
            self._refused_since = self.clock()
            if self.mode is Mode.LOCKSTEP and self.peer is not None:
                self.log(
                    f"the autopilot's port {self.peer[0]}:{self.peer[1]} is closed (ICMP port unreachable): "
                    f"it is lost unless it answers within {PORT_CLOSED_LOST_S:g} s"
                )

    def _drain_port_errors(self) -> bool:
        """Empty the socket's error queue (else it stays readable for poll); True if an entry was about a
        datagram to the peer (or the queue cannot be read: then trust the error)."""
        if not _MSG_ERRQUEUE:
            return True
        about_peer = False
        for _ in range(64):
            try:
                _data, _anc, _flags, addr = self.sock.recvmsg(512, 512, _MSG_ERRQUEUE)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                return True
            about_peer = about_peer or addr == self.peer
        return about_peer

    def _recv_datagram(self, timeout_s: float, spin_s: float) -> tuple[bytes, tuple] | None:
        """The next datagram and its sender within ``timeout_s`` (None if none), polling the first
        ``spin_s`` of it."""
        sock = self.sock
        try:  # an answer already there costs no select()
            return sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):
            pass
        except ConnectionRefusedError:  # reported for a datagram we sent to a closed port: nothing to read
            self._port_closed()
            return None
        except OSError:
            return None
        if spin_s > 0.0:
            # Poll readiness (lockless in the kernel: the autopilot's sendto does not contend with us),
            # yielding the CPU to anything else runnable between two looks.
            poll = self._poller.poll
            spin_until = _now() + min(spin_s, timeout_s)
            while not poll(0):
                if _now() >= spin_until:
                    break
                _yield()
            else:
                return self._recv_ready()
        remaining = timeout_s - min(spin_s, timeout_s)
        if remaining <= 0.0:
            return None
        try:
            if not select.select([sock], [], [], remaining)[0]:
                return None
        except InterruptedError:
            return None
        return self._recv_ready()

    def _recv_ready(self) -> tuple[bytes, tuple] | None:
        """recvfrom on the socket that was just reported readable."""
        try:
            return self.sock.recvfrom(65535)
        except (BlockingIOError, InterruptedError):  # readable for an error queue entry only
            self._port_closed()
            return None
        except ConnectionRefusedError:
            self._port_closed()
            return None
        except OSError:
            return None

    def _recv(self, timeout_s: float, spin_s: float = 0.0) -> list[Answer]:
        """The HIL_ACTUATOR_CONTROLS of the next datagram within ``timeout_s`` ([] if none); any valid
        MAVLink datagram teaches the peer, messages of other types are counted."""
        got = self._recv_datagram(max(timeout_s, 0.0), spin_s)
        if got is None:
            return []
        data, addr = got
        c0 = self.clock()
        a = fast_answer(data)
        if a is not None:
            answers = [a]
        else:  # anything else: pymavlink, with its bad-packet accounting
            msgs, bad = decode_datagram(self.rx, data)
            self.stats.bad_packets += bad
            answers = [Answer.of(m) for m in msgs if m.get_msgId() == _MSG_ACTUATORS]
            self.stats.other_messages += len(msgs) - len(answers)
            if msgs:
                self._heard(addr, msgs[0].get_srcSystem())
        self.stats.decode_s += self.clock() - c0
        if answers:
            self._heard(addr, answers[0].src_system)
        return answers

    def _heard(self, addr: tuple[str, int], sysid: int) -> None:
        """A valid MAVLink datagram from ``addr``: the peer (and its port is open)."""
        if addr != self.peer:
            if self.peer is None:
                self.log(
                    f"autopilot heard from {addr[0]}:{addr[1]} (system {sysid}); "
                    + ("holding t=0 until its first HIL_ACTUATOR_CONTROLS" if self.cfg.hold_start
                       else "free-running until its first HIL_ACTUATOR_CONTROLS")
                )
            else:
                self.log(f"autopilot address changed {self.peer[0]}:{self.peer[1]} -> {addr[0]}:{addr[1]}")
            self.peer = addr
        self._refused_since = None

    def _lockstep_established(self, t_usec: int) -> None:
        self._established = True
        self.stats.lockstep_since_usec = t_usec
        self.log(f"{LOCKSTEP_MARKER} with {self.peer[0]}:{self.peer[1]} at t={t_usec / USEC_PER_S:.3f} s")

    def _non_lockstep(self, msg) -> np.ndarray:
        if not self._warned_no_lockstep:
            self._warned_no_lockstep = True
            self.log("autopilot answers without the lockstep flag: flying without lockstep")
        self._free_cmd = motor_cmd_from(msg)
        if self.mode is not Mode.FREE_RUN:
            self._enter(Mode.FREE_RUN)
        return self._free_cmd

    def _await_answer(self, t_usec: int) -> np.ndarray | None:
        """Lockstep: the motor command answering the set of ``t_usec``; None if the autopilot is lost or a
        stop was requested. Resends the set after each ``resend_timeout_s`` without an answer."""
        cfg, clock, st = self.cfg, self.clock, self.stats
        t_first = t_sent = clock()
        lost_at = t_first + cfg.lost_timeout_s
        resend_cost_s = 0.0  # resends count as send time, not wait time
        decode_before_s = st.decode_s  # decoding counts as decode time, not wait time
        spin_s = self._spin_s
        self._spin_s = 0.0  # unless this answer comes quickly
        try:
            while self._stop_reason is None:
                now = clock()
                if now >= lost_at:
                    st.lost += 1
                    self.log(
                        f"autopilot lost: no HIL_ACTUATOR_CONTROLS for {cfg.lost_timeout_s:.1f} s "
                        f"(waiting for the answer to t={t_usec / USEC_PER_S:.3f} s, "
                        f"{st.resends} resends so far)"
                    )
                    return None
                refused = self._refused_since
                if refused is not None and now - refused >= PORT_CLOSED_LOST_S and refused >= t_first:
                    st.lost += 1
                    self.log(
                        f"autopilot lost: its port is closed (no HIL_ACTUATOR_CONTROLS for "
                        f"{now - t_first:.1f} s, waiting for the answer to t={t_usec / USEC_PER_S:.3f} s)"
                    )
                    return None
                resend_at = t_sent + cfg.resend_timeout_s
                if now >= resend_at:
                    self._send_set()
                    st.resends += 1
                    t_sent = clock()
                    resend_cost_s += t_sent - now
                    continue
                answers = self._recv(min(resend_at, lost_at) - now, spin_s)
                spin_s = 0.0  # poll once per answer, then sleep on the socket
                for m in answers:
                    if not m.flags & _LOCKSTEP:
                        return self._non_lockstep(m)
                    if m.time_usec == t_usec:
                        if not self._established:  # --hold-start: the first answer, at t = 0
                            self._enter(Mode.LOCKSTEP)  # pace from now, not from when the hold began
                            self._lockstep_established(t_usec)
                        elif clock() - t_first < SPIN_S:
                            self._spin_s = SPIN_S  # a fast autopilot: poll for its next answer too
                        return motor_cmd_from(m)
                    st.stale += 1
            return None
        finally:
            st.wait_s += clock() - t_first - resend_cost_s - (st.decode_s - decode_before_s)

    def _poll_free_run(self, t_usec: int) -> np.ndarray | None:
        """Free-run: read datagrams until shortly before the next deadline; the first lockstep answer switches
        to lockstep (for this very set if it answers it, else by waiting for the answer to this set)."""
        c0 = self.clock()
        decode_before_s = self.stats.decode_s
        deadline = self.pacer.deadline_s(self._step + 1) - 1.5e-3  # socket timeouts round up to whole ms
        cmd = None
        await_this_set = False
        while self._stop_reason is None and cmd is None and not await_this_set:
            for m in self._recv(deadline - self.clock()):
                if not m.flags & _LOCKSTEP:
                    self._non_lockstep(m)
                    continue
                self._enter(Mode.LOCKSTEP)
                self._lockstep_established(t_usec)
                if m.time_usec == t_usec:
                    cmd = motor_cmd_from(m)
                else:
                    self.stats.stale += 1  # the answer to an earlier set: wait for the one to this set
                    await_this_set = True
                break
            if self.clock() >= deadline:
                break
        self.stats.wait_s += self.clock() - c0 - (self.stats.decode_s - decode_before_s)
        if await_this_set:
            return self._await_answer(t_usec)
        if cmd is None:
            cmd = self._free_cmd
        return cmd

    def _wait_for_peer(self) -> bool:
        port = self.sock.getsockname()[1]
        self.log(f"waiting for the autopilot on udp {LOCALHOST}:{port} (world paused at t=0)")
        while self._stop_reason is None:
            self._recv(0.1)
            if self.peer is not None:
                return True
        return False

    # -- the loop -----------------------------------------------------------------------------------------

    def _publish(self, tr, cmd: np.ndarray) -> None:
        t_s = tr.time_usec / USEC_PER_S
        veh = self.plant.params
        volts = (cmd * veh.v_max_v).tolist()
        rotor = tr.rotor_rad_s.tolist()
        k_e, r_dc = veh.k_e_v_s, veh.r_dc_ohm
        try:
            self.publish(
                "state",
                {
                    "t_s": t_s,
                    "time_usec": tr.time_usec,
                    "p_ned_m": tr.p_ned_m.tolist(),
                    "v_ned_m_s": tr.v_ned_m_s.tolist(),
                    "q_wxyz": tr.q_wxyz.tolist(),
                    "euler_rad": tr.euler_rad.tolist(),
                    "omega_frd_rad_s": tr.omega_frd_rad_s.tolist(),
                    "specific_force_frd_m_s2": tr.specific_force_frd_m_s2.tolist(),
                    "landed": bool(tr.landed),
                    "crashed": bool(tr.crashed),
                    "link": self.mode.name.lower(),
                },
            )
            self.publish(
                "motors",
                {
                    "t_s": t_s,
                    "motor_cmd_01": cmd.tolist(),
                    "voltage_v": volts,
                    "rotor_rad_s": rotor,
                    # Electrical power drawn by each DC motor now, V·(V − k_e·ω)/R_DC with the true plant's
                    # constants (the command just received, the rotor speed now: the offline loop's energy).
                    "power_w": [u * (u - k_e * om) / r_dc for u, om in zip(volts, rotor, strict=True)],
                },
            )
        except Exception:  # noqa: BLE001 - telemetry must never stop the simulation
            self.stats.publish_errors += 1

    def run(self) -> ExitStatus:
        """Run until the duration is reached, a stop is requested or the autopilot is lost."""
        cfg, st, plant, clock = self.cfg, self.stats, self.plant, self.clock
        duration_usec = None if cfg.duration_s is None else round(cfg.duration_s * USEC_PER_S)
        st.wall_start_s = clock()
        st.sim_start_usec = plant.time_usec
        self._next_gps_usec = self._next_publish_usec = plant.time_usec
        status = ExitStatus.STOPPED
        if self.mode is Mode.WAITING and not self._wait_for_peer():
            return self._finish(status)
        if self.mode is Mode.FREE_RUN:
            port = self.sock.getsockname()[1]
            self.log(f"free-running from t=0 with motors off; HIL on udp {LOCALHOST}:{port}")
        st.wall_start_s = clock()  # the world starts now
        # --hold-start: lockstep on the very first set (re-sent until answered), no free-run at all.
        self._enter(Mode.LOCKSTEP if cfg.hold_start else Mode.FREE_RUN)
        paced = cfg.speed > 0
        speed = cfg.speed
        record = cfg.record
        tv = self._tv
        sensors = self.sensors
        deferred = None  # (truth_of arguments, command) of a step whose telemetry is still to publish
        while True:
            if self._stop_reason is not None:
                status = ExitStatus.STOPPED
                break
            if duration_usec is not None and plant.time_usec >= duration_usec:
                status = ExitStatus.DURATION_REACHED
                break
            c0 = clock()
            plant.truth_into(tv)
            st.physics_s += clock() - c0
            t_usec = plant.time_usec
            self._set = self._pack_set(t_usec)
            if self.peer is not None:
                self._send_set()
                st.sets_sent += 1
            # While the autopilot computes: the next block of IMU noise if this one is used up, and the
            # previous step's telemetry.
            if sensors.noise_used_up():
                c0 = clock()
                sensors.refill_noise()
                st.sensors_s += clock() - c0
            if deferred is not None:
                self._publish(truth_of(*deferred[:5]), deferred[5])
                deferred = None
            lockstep = self.mode is Mode.LOCKSTEP
            cmd = self._await_answer(t_usec) if lockstep else self._poll_free_run(t_usec)
            if cmd is None:  # stop requested, or the autopilot is lost
                if self._stop_reason is not None:
                    continue
                if cfg.on_lost == "exit":
                    status = ExitStatus.AUTOPILOT_LOST
                    break
                self.log("back to free-run with motors off until the autopilot answers again")
                self._free_cmd = self._zero_cmd
                self._enter(Mode.FREE_RUN)
                cmd = self._free_cmd
            if self.mode is Mode.LOCKSTEP:
                st.lockstep_steps += 1
            else:
                st.free_run_steps += 1
            if record:
                self._rec_t.append(t_usec)
                self._rec_x.append(plant.x.tobytes())
                self._rec_cmd.append(cmd.tobytes())
            if self.publish is not None and self.publish_period_usec and t_usec >= self._next_publish_usec:
                # Published once the next set is out: off the lockstep's critical path (the Truth built then).
                deferred = (t_usec, tv.copy(), plant.landed, plant.touchdown_speed_m_s, plant.crashed, cmd)
                self._next_publish_usec += self.publish_period_usec
                if self._next_publish_usec <= t_usec:
                    self._next_publish_usec = t_usec + self.publish_period_usec
            c0 = clock()
            plant.advance(cmd, self.period_s)
            c1 = clock()
            st.physics_s += c1 - c0
            self._step += 1
            self.pacer.wait(self._step)
            c2 = clock()
            st.pace_s += c2 - c1
            if paced and self.mode is Mode.LOCKSTEP:
                self._track_drift(c2, plant.time_usec, speed)
        if deferred is not None:
            self._publish(truth_of(*deferred[:5]), deferred[5])
        return self._finish(status)

    def _track_drift(self, wall_s: float, t_usec: int, speed: float) -> None:
        """Simulated time against wall time since paced lockstep began (pacing re-anchors count as drift)."""
        a = self._drift_anchor
        if a is None:
            self._drift_anchor = (wall_s, t_usec)
            return
        d = (wall_s - a[0]) - (t_usec - a[1]) / USEC_PER_S / speed
        st = self.stats
        st.drift_end_s = d
        if abs(d) > st.drift_max_s:
            st.drift_max_s = abs(d)

    def _finish(self, status: ExitStatus) -> ExitStatus:
        st = self.stats
        st.wall_end_s = self.clock()
        st.sim_end_usec = self.plant.time_usec
        st.jitter_s = self.pacer.jitter_stats_s()
        st.period_err_s = self.pacer.period_error_stats_s()
        st.pace_slips = self.pacer.slips
        return status

