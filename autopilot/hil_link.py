"""The autopilot's end of the HIL link: the simulator's sets in, one HIL_ACTUATOR_CONTROLS answer out per set.

Lockstep in PX4 ``SimulatorMavlink`` style, plumbing only (the control step is the runtime's).

The simulator binds UDP 127.0.0.1:4560+N; the autopilot sends from an ephemeral port: a HEARTBEAT at start and
at 1 Hz (wall clock) so the simulator knows where to send, then one ``HIL_ACTUATOR_CONTROLS`` per
``HIL_SENSOR``.

Each control period the simulator sends ``HIL_SENSOR(time_usec)``, ``HIL_STATE_QUATERNION`` and ``ODOMETRY``
(same time_usec), and ``HIL_GPS`` at 10 Hz. :meth:`HilLink.poll` returns a :class:`SensorFrame` when the
newest unanswered HIL_SENSOR has its ODOMETRY (the default state source); the runtime runs one control step
and calls :meth:`HilLink.answer`. Rules:

- a HIL_SENSOR whose time_usec was already answered (the simulator resends when an answer is late or lost)
  gets the same bytes again, without another control step (:attr:`HilLink.resent_answers`);
- while the simulator free-runs before the first answer several HIL_SENSOR may queue up: only the newest is
  answered, older ones are skipped (:attr:`HilLink.skipped`);
- a HIL_SENSOR whose ODOMETRY does not arrive within :data:`ODOMETRY_WAIT_S` (wall) is answered with the
  newest ODOMETRY seen (:attr:`HilLink.stale_states`), so a lost datagram never stalls the pair;
- time going backwards by more than the answer cache is a stale, reordered or forged datagram (a lossy link holds
  sets back for dozens of periods), ignored and counted (:attr:`HilLink.old_sensors`) — unless the simulator has
  sent nothing newer for :data:`RESTART_CONFIRM_S`: then it did restart, reported by :attr:`SensorFrame.restarted`
  (and :attr:`SensorFrame.restarted_in_air` when the vehicle was armed in the air, ``in_air()``).

Only the simulator's frames count: the socket is connected to its address (the kernel drops other senders), the
fast path takes only its system and component ids, and on the pymavlink path frames of unknown message ids (never
CRC-checked by pymavlink) and of other senders are counted (:attr:`HilLink.foreign`) and dropped. With
``signing`` every frame sent is signed and every frame received must be correctly signed (no unsigned
exceptions on the HIL link); refusals are counted in :attr:`HilLink.refused`.

Rotor speeds: the simulator's RAW_RPM (motors 1..4, with each HIL_GPS) land in :attr:`HilLink.rotor_rpm`
(:attr:`HilLink.rpm_reports` counts complete reports) for the failure detector. They come in a datagram of their
own right after the set, which pymavlink decodes (~33 µs for the four frames, warm): a datagram the scanner refuses
while the step's set is complete is kept and decoded after the answer (:meth:`HilLink.process_later`), so the
simulator does not wait for it, and the detector always sees a report from the step after the set it came
with (before, the step of its set or the next, depending on which datagram the loop read first).

Faults: :meth:`HilLink.send_command` forwards a MAV_CMD_INJECT_FAILURE to the simulator as COMMAND_INT; its
COMMAND_ACKs are collected in :attr:`HilLink.command_acks` (:mod:`autopilot.services.failure_injection`).

Hot path: the simulator's datagrams (the four HIL messages, one a datagram or a whole set in one) are
CRC-checked and read by one jitted call (:mod:`autopilot.hil_wire`): of HIL_SENSOR only ``time_usec`` and
``id``, of ODOMETRY only its head (time .. body rates, an :class:`Odometry`). The frames are kept and full
pymavlink message objects built only when read (HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION: telemetry, after
the answer has gone out). Anything the scanner refuses goes through pymavlink. The answer is packed by a
:class:`~quadsil_common.fastmav.FramePacker`, byte-identical to pymavlink's encoder.
"""

from __future__ import annotations

import errno
import math
import select
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass
from operator import itemgetter

import numpy as np

from autopilot import hil_wire as W
from autopilot.links import Addr
from quadsil_common import signing as S
from quadsil_common.fastmav import FramePacker, LazyFrame, MessageLayout, pack_message
from quadsil_common.mav import mavlink, new_codec
from quadsil_common.udp import RECV_BYTES, decode_datagram

HEARTBEAT_PERIOD_S = 1.0
ODOMETRY_WAIT_S = 0.05
ANSWER_CACHE = 32
MAX_TIME_USEC = 2**63  # time_usec at or above it is refused: the HIL reader and the answer are int64-exact below
RESTART_CONFIRM_S = 1.0  # wall: only older HIL_SENSORs this long while in the air = the simulator restarted
HIL_LINK_ID = 2  # signing link_id of the HIL link (GCS 0, API 1)
SIM_COMPID = mavlink.MAV_COMP_ID_IMU  # the simulator's component (simulator.hil.SIM_COMPONENT_ID)
N_CONTROLS = 16
_UNUSED_CONTROLS = (0.0,) * (N_CONTROLS - 4)
_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP
_MODE_DISARMED = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
_MODE_ARMED = _MODE_DISARMED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_MSG_HIL_SENSOR = mavlink.MAVLINK_MSG_ID_HIL_SENSOR
_MSG_ODOMETRY = mavlink.MAVLINK_MSG_ID_ODOMETRY
_MSG_HIL_GPS = mavlink.MAVLINK_MSG_ID_HIL_GPS
_MSG_HIL_STATE_QUATERNION = mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
_MSG_COMMAND_ACK = mavlink.MAVLINK_MSG_ID_COMMAND_ACK
_MSG_RAW_RPM = mavlink.MAVLINK_MSG_ID_RAW_RPM
MAX_ACKS = 64  # simulator COMMAND_ACKs kept until the runtime takes them
MAX_LATER = 64  # datagrams kept for after the answer (beyond it they are decoded at once)
HIL_FROM_SIMULATOR = (  # what the simulator sends (read by autopilot.hil_wire)
    mavlink.MAVLink_hil_sensor_message,
    mavlink.MAVLink_hil_gps_message,
    mavlink.MAVLink_hil_state_quaternion_message,
    mavlink.MAVLink_odometry_message,
)


class Odometry(tuple):
    """The head of an ODOMETRY message (frame LOCAL_NED, child frame LOCAL_NED: p and v NED, rates FRD), in
    wire order — all the state source reads; attribute names as pymavlink's."""

    __slots__ = ()
    time_usec = property(itemgetter(0))
    x = property(itemgetter(1))
    y = property(itemgetter(2))
    z = property(itemgetter(3))
    q = property(itemgetter(slice(4, 8)))
    vx = property(itemgetter(8))
    vy = property(itemgetter(9))
    vz = property(itemgetter(10))
    rollspeed = property(itemgetter(11))
    pitchspeed = property(itemgetter(12))
    yawspeed = property(itemgetter(13))

    @classmethod
    def of_message(cls, m) -> Odometry:
        return cls((m.time_usec, m.x, m.y, m.z, *m.q[:4], m.vx, m.vy, m.vz, m.rollspeed, m.pitchspeed, m.yawspeed))


@dataclass(slots=True)
class SensorFrame:
    """Everything needed for one control step at ``time_usec``."""

    time_usec: int
    sensor: object  # HIL_SENSOR: a pymavlink message, or a LazyFrame (``.message()`` builds it)
    odometry: Odometry | None  # ODOMETRY of the same time_usec (or the newest, if stale)
    stale: bool = False
    restarted: bool = False
    restarted_in_air: bool = False  # restarted, and the vehicle was armed in the air (the runtime may say so)


class HilLink:
    """UDP client of the simulator's HIL port.

    ``signing``: a :class:`~quadsil_common.signing.Signing` of its own (None: unsigned); ``in_air()``: armed and
    not landed (a HIL_SENSOR from the past is then no restart, see the module doc)."""

    def __init__(
        self, sim_addr: Addr, sysid: int, compid: int, clock=time.monotonic,
        signing: S.Signing | None = None, in_air=lambda: False,
    ):
        self.sim_addr = sim_addr
        self.clock = clock
        self.in_air = in_air
        self.sim_ids = (sysid, SIM_COMPID)
        self.signer = signing.for_link(HIL_LINK_ID) if signing is not None else None
        self.codec = new_codec(sysid, compid)
        self.parser = new_codec(sysid, compid)
        self._scan = W.HilScanner(sysid, SIM_COMPID, signed=self.signer is not None)
        # How to build the messages of the frames kept (LazyFrame): HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION.
        self._layout_sensor, self._layout_gps, self._layout_hsq = (MessageLayout(c) for c in HIL_FROM_SIMULATOR[:3])
        self._p_actuators = FramePacker(mavlink.MAVLink_hil_actuator_controls_message, self.codec,
                                        signer=self.signer)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind((sim_addr[0], 0))
        # Connected: the kernel keeps only the simulator's datagrams, and a send skips the address lookup
        # (~1 µs less on the lockstep's critical path). UDP connect sends nothing: the simulator may start later.
        self.sock.connect(sim_addr)
        self.sock.setblocking(False)
        self._poller = select.poll()
        self._poller.register(self.sock, select.POLLIN)
        self.answers: OrderedDict[int, bytes] = OrderedDict()
        self.last_answered_usec = -1
        self.pending: object | None = None  # newest unanswered HIL_SENSOR
        self.pending_usec = -1  # its time_usec
        self.pending_since_s = 0.0
        self.odometry: dict[int, Odometry] = {}  # time_usec -> ODOMETRY (a few)
        self.latest_odometry = None
        self._latest_gps = None  # a message, or a LazyFrame until read
        self._latest_state_q = None
        self.last_sensor_wall_s: float | None = None
        self.last_heartbeat_wall_s = -1e9
        self.bad_packets = 0
        self.resent_answers = 0
        self.skipped = 0
        self.stale_states = 0
        self.sensors_received = 0
        self.send_errors = 0
        self.armed_for_heartbeat = False
        self.old_sensors = 0  # HIL_SENSORs from the past ignored while in the air
        self.foreign = 0  # frames of unknown message ids or of another sender (pymavlink path)
        self.refused = dict.fromkeys(S.VERDICTS[1:], 0)  # signing: frames refused, by reason
        self.command_acks: list[tuple[int, int, int]] = []  # (command, result, result_param2) from the simulator
        self.rotor_rpm = [0.0] * 4  # RAW_RPM of motors 1..4 (the simulator's rotor speeds, 10 Hz)
        self.rpm_reports = 0  # complete reports (index 3 received)
        self._current_s = -1e9  # wall time of the newest HIL_SENSOR that was not from the past
        self._later: list[bytes] = []  # datagrams kept for after the answer (see receive)
        self._pending_in_air_restart = False

    def fileno(self) -> int:
        return self.sock.fileno()

    @property
    def latest_gps(self):
        """The newest HIL_GPS (None before the first)."""
        g = self._latest_gps
        if type(g) is LazyFrame:
            g = self._latest_gps = g.message()
        return g

    @latest_gps.setter
    def latest_gps(self, msg) -> None:
        self._latest_gps = msg

    @property
    def latest_state_q(self):
        """The newest HIL_STATE_QUATERNION (None before the first)."""
        q = self._latest_state_q
        if type(q) is LazyFrame:
            q = self._latest_state_q = q.message()
        return q

    @latest_state_q.setter
    def latest_state_q(self, msg) -> None:
        self._latest_state_q = msg

    def close(self) -> None:
        if self.signer is not None:
            self.signer.signing.persist()
        self.sock.close()

    # --- send ---------------------------------------------------------------------------------------------
    def _send(self, msg) -> bytes:
        buf = pack_message(msg, self.codec, self.signer)
        self.codec.seq = (self.codec.seq + 1) % 256
        self._sendto(buf)
        return buf

    def _sendto(self, buf: bytes) -> None:
        try:
            self.sock.send(buf)
        except OSError:
            self.send_errors += 1  # simulator not up yet (ECONNREFUSED) or buffer full: it resends

    def heartbeat_due(self) -> None:
        """HEARTBEAT to the simulator at start and every second (wall clock)."""
        now = self.clock()
        if now - self.last_heartbeat_wall_s >= HEARTBEAT_PERIOD_S:
            self.last_heartbeat_wall_s = now
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if self.armed_for_heartbeat:
                base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            self._send(
                self.codec.heartbeat_encode(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, 0, mavlink.MAV_STATE_ACTIVE
                )
            )

    def send_command(self, command: int, params: tuple, x: int, y: int) -> None:
        """A COMMAND_INT to the simulator (a forwarded MAV_CMD_INJECT_FAILURE: ``params`` = param1..4, ``x``,
        ``y`` = whole seconds and µs of the simulated time it applies from; docs/mavlink.md#simulator-link-hil).
        Its COMMAND_ACK arrives in :attr:`command_acks`."""
        p = tuple(float(v) for v in params) + (0.0,) * (4 - len(params))
        self._send(self.codec.command_int_encode(
            self.sim_ids[0], SIM_COMPID, mavlink.MAV_FRAME_MISSION, command, 0, 0, *p[:4], x, y, 0.0
        ))

    def answer(self, time_usec: int, motor_cmd, armed: bool) -> None:
        """The one HIL_ACTUATOR_CONTROLS for HIL_SENSOR(time_usec): controls[0..3] = motors, LOCKSTEP flag."""
        c0, c1, c2, c3 = motor_cmd.tolist()[:4] if type(motor_cmd) is np.ndarray else map(float, motor_cmd[:4])
        # Wire order of HIL_ACTUATOR_CONTROLS: time_usec, flags, controls[16], mode.
        buf = self._p_actuators.pack(
            time_usec, _LOCKSTEP, c0, c1, c2, c3, *_UNUSED_CONTROLS, _MODE_ARMED if armed else _MODE_DISARMED
        )
        self._sendto(buf)
        self.answers[time_usec] = buf
        while len(self.answers) > ANSWER_CACHE:
            self.answers.popitem(last=False)
        if time_usec > self.last_answered_usec:
            self.last_answered_usec = time_usec
        if self.pending_usec == time_usec:
            self.pending = None
            self.pending_usec = -1
        odometry = self.odometry
        if odometry:
            for t in [t for t in odometry if t <= time_usec]:
                del odometry[t]

    # --- receive --------------------------------------------------------------------------------------------
    def receive(self, max_datagrams: int = 512) -> None:
        """Drain the socket; resend cached answers at once; remember the newest pending HIL_SENSOR."""
        more = self._poller.poll
        if self._later and not self._set_complete():
            self.process_later()  # the answer went out (the runtime did not take them): in arrival order
        for i in range(max_datagrams):
            # Once a set is complete, look before reading again: a poll costs a third of the failing recvfrom.
            if i and self._set_complete() and not more(0):
                return
            try:
                data, _addr = self.sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno != errno.ECONNREFUSED:
                    self.send_errors += 1
                continue
            found = self._scan(data)
            if found != W.REFUSED:  # the simulator's HIL frames, CRC-checked and read in one jitted call
                if self.signer is None or self._signed(found, data):
                    self._take(found, data)
                continue
            if len(self._later) < MAX_LATER and self._set_complete():
                self._later.append(data)  # the step's set is complete: read after its answer (process_later)
                continue
            self._general(data)

    def _set_complete(self) -> bool:
        """A HIL_SENSOR waits for its answer and its ODOMETRY is here: the control step can run."""
        return self.pending is not None and self.pending_usec in self.odometry

    def process_later(self) -> None:
        """The datagrams :meth:`receive` kept for after the answer (RAW_RPM, COMMAND_ACK), which pymavlink
        decodes while the simulator integrates instead of while it waits."""
        if not self._later:
            return
        later, self._later = self._later, []
        for data in later:
            self._general(data)

    def _general(self, data: bytes) -> None:
        """A datagram the scanner refused: pymavlink decodes it, bad frames counted, only the simulator's kept."""
        msgs, bad = decode_datagram(self.parser, data)
        self.bad_packets += bad
        for m in msgs:
            if type(m) is mavlink.MAVLink_unknown or (m.get_srcSystem(), m.get_srcComponent()) != self.sim_ids:
                self.foreign += 1  # unknown ids are not CRC-checked by pymavlink; others are not the simulator
                continue
            if self.signer is not None:
                verdict = self.signer.check(m.get_msgbuf())
                if verdict != S.ACCEPTED:
                    self.refused[S.VERDICTS[verdict]] += 1
                    continue
            self._handle(m)

    def _signed(self, found: int, data: bytes) -> bool:
        """Every frame the scanner found is correctly signed (else the datagram is dropped, the refusal counted)."""
        ints = self._scan.ints.tolist()
        check = self.signer.check
        for k in range(4):
            if found & (1 << k):
                a, b = ints[W.I_SPANS + 2 * k], ints[W.I_SPANS + 2 * k + 1]
                verdict = check(data[a:b])
                if verdict != S.ACCEPTED:
                    self.refused[S.VERDICTS[verdict]] += 1
                    return False
        return True

    def _take(self, found: int, data: bytes) -> None:
        """What :class:`~autopilot.hil_wire.HilScanner` read of one datagram, in the simulator's set order."""
        sc = self._scan
        ints = sc.ints.tolist()
        s = W.I_SPANS
        if found & W.HAS_SENSOR:
            sensor = LazyFrame(self._layout_sensor, data[ints[s] : ints[s + 1]])
            self._on_sensor(ints[W.I_SENSOR_T], ints[W.I_SENSOR_ID], sensor)
        if found & W.HAS_GPS:
            self._latest_gps = LazyFrame(self._layout_gps, data[ints[s + 2] : ints[s + 3]])
        if found & W.HAS_HSQ:
            self._latest_state_q = LazyFrame(self._layout_hsq, data[ints[s + 4] : ints[s + 5]])
        if found & W.HAS_ODOMETRY:
            self._on_odometry(Odometry((ints[W.I_ODOM_T], *sc.floats.tolist())))

    def _handle(self, m) -> None:
        """A message pymavlink decoded (a datagram the scanner refused)."""
        mid = m.get_msgId()
        if mid == _MSG_HIL_SENSOR:
            self._on_sensor(int(m.time_usec), getattr(m, "id", 0), m)
        elif mid == _MSG_ODOMETRY:
            self._on_odometry(Odometry.of_message(m))
        elif mid == _MSG_HIL_GPS:
            self._latest_gps = m
        elif mid == _MSG_HIL_STATE_QUATERNION:
            self._latest_state_q = m
        elif mid == _MSG_RAW_RPM:
            i = m.index
            if 0 <= i < 4 and math.isfinite(m.frequency):
                self.rotor_rpm[i] = m.frequency
                if i == 3:
                    self.rpm_reports += 1
        elif mid == _MSG_COMMAND_ACK and len(self.command_acks) < MAX_ACKS:
            self.command_acks.append((m.command, m.result, m.result_param2))

    def _on_sensor(self, t: int, sensor_id: int, m) -> None:
        if sensor_id != 0:
            return  # secondary IMU instances do not clock the loop (PX4: id 0 only)
        if not 0 <= t < MAX_TIME_USEC:
            self.bad_packets += 1  # no simulator's clock reads 292 000 years; the answer could not carry it
            return
        now = self.clock()
        cached = self.answers.get(t)
        in_air_restart = False
        if cached is None and t < self.last_answered_usec:
            if now - self._current_s < RESTART_CONFIRM_S:
                self.old_sensors += 1  # from the past: a stale, reordered or forged datagram, not a restart
                return
            in_air_restart = self.in_air()  # nothing newer for RESTART_CONFIRM_S: the simulator did restart
        else:
            self._current_s = now
        self.sensors_received += 1
        self.last_sensor_wall_s = now
        if cached is not None:
            self.resent_answers += 1
            if self.signer is not None:  # fresh timestamp: the same bytes again would be refused as a replay
                cached = self.answers[t] = S.resign(cached, self.signer)
            self._sendto(cached)
            return
        if self.pending is not None:
            if t <= self.pending_usec:
                return  # a resend of what is already pending
            self.skipped += 1
        self.pending = m
        self.pending_usec = t
        self.pending_since_s = now
        self._pending_in_air_restart = in_air_restart

    def _on_odometry(self, o: Odometry) -> None:
        t = o[0]
        if not 0 <= t < MAX_TIME_USEC:
            self.bad_packets += 1
            return
        if t < self.last_answered_usec and t != self.pending_usec:
            self.old_sensors += 1  # from the past, as for HIL_SENSOR: not a state to fly on
            return
        self.latest_odometry = o
        if t > self.last_answered_usec or t not in self.answers:
            self.odometry[t] = o
            if len(self.odometry) > 8:
                del self.odometry[min(self.odometry)]

    def poll(self) -> SensorFrame | None:
        """The frame to run the next control step on, if it is complete (or its ODOMETRY is overdue)."""
        m = self.pending
        if m is None:
            return None
        t = self.pending_usec
        restarted = t < self.last_answered_usec and t not in self.answers
        in_air = restarted and self._pending_in_air_restart
        odo = self.odometry.get(t)
        if odo is not None:
            return SensorFrame(t, m, odo, restarted=restarted, restarted_in_air=in_air)
        if self.clock() - self.pending_since_s > ODOMETRY_WAIT_S:
            self.stale_states += 1
            return SensorFrame(t, m, self.latest_odometry, stale=True, restarted=restarted, restarted_in_air=in_air)
        return None

    def reset(self) -> None:
        """Forget the lockstep history (after a simulator restart)."""
        self.answers.clear()
        self.last_answered_usec = -1
        self.odometry.clear()

    def sim_alive(self, timeout_s: float) -> bool:
        return self.last_sensor_wall_s is not None and self.clock() - self.last_sensor_wall_s <= timeout_s
