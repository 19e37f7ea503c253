"""The simulator's HIL socket: sends each set to the autopilot, reads its answers, notices its port closing.

One UDP socket bound on 127.0.0.1 (4560+N), non-blocking. The peer (:attr:`HilSocket.peer`) is the sender of
the first *authentic* frame: a CRC-checked HEARTBEAT or HIL_ACTUATOR_CONTROLS from the expected autopilot
(system 1+N, component 1) — correctly signed when signing is on. Frames of unknown message ids (pymavlink returns
them before checking their CRC), of other senders or kinds never register or move the peer. Before lockstep an
authentic frame from elsewhere moves it (an autopilot restarted on a new port); in lockstep only once the
current peer has been silent for :data:`PEER_MOVE_AFTER_S` or its port is reported closed. Answers from an
address that is not the peer are ignored (:attr:`HilSocket.foreign`). Datagrams that are not MAVLink (or fail
their CRC) are counted as bad. The autopilot's usual answer, one MAVLink 2 HIL_ACTUATOR_CONTROLS, is read with
a precompiled struct and its CRC checked (:func:`fast_answer`); anything else goes through pymavlink
(:func:`quadsil_common.udp.decode_datagram`). With a ``signer`` (docs/security.md#signing) only correctly
signed frames count; refusals are counted by reason (:attr:`HilSocket.refused`).

A dead autopilot is told apart from a slow one by the kernel: on Linux, with ``IP_RECVERR``, an ICMP "port
unreachable" for a datagram sent to the peer lands in the socket's error queue (:attr:`HilSocket.refused_since`);
:mod:`simulator.lockstep` then gives up after :data:`PORT_CLOSED_LOST_S` instead of the full lost timeout.
"""

from __future__ import annotations

import select
import socket
import struct
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from quadsil_common import signing as S
from quadsil_common.fastmav import FRAME_OVERHEAD, HEADER_LEN_V2, MAGIC_V2, crc16
from quadsil_common.mav import mavlink, new_codec
from quadsil_common.ports import LOCALHOST
from quadsil_common.udp import RECV_BYTES, decode_datagram, refused_destinations, report_refusals, wait_readable
from simulator.hil_stats import HilStats

_ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED
_MSG_ACTUATORS = mavlink.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS
_ACTUATORS_LEN = mavlink.MAVLink_hil_actuator_controls_message.unpacker.size  # 81-byte payload
_ACTUATORS_CRC_EXTRA = bytes((mavlink.MAVLink_hil_actuator_controls_message.crc_extra,))
_ACTUATORS_HEAD = struct.Struct("<QQ4f")  # wire order: time_usec, flags, controls[0..3] (..15), mode (byte 80)
PORT_CLOSED_LOST_S = 0.5  # the autopilot's port refuses datagrams this long: it is gone, do not wait longer
PEER_MOVE_AFTER_S = 0.5  # in lockstep the peer moves only after this long without a frame from it (wall)
AUTOPILOT_COMPID = mavlink.MAV_COMP_ID_AUTOPILOT1
_PEER_KINDS = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, _MSG_ACTUATORS})  # what may register or move the peer
_MSG_COMMAND_INT = mavlink.MAVLINK_MSG_ID_COMMAND_INT  # a forwarded MAV_CMD_INJECT_FAILURE (simulator.faults)
MAX_COMMANDS = 64  # commands kept until the loop takes them: a flood cannot grow the list

__all__ = ["PORT_CLOSED_LOST_S", "Answer", "HilSocket", "fast_answer", "motor_cmd_from", "open_hil_socket"]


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


def fast_answer(data: bytes, signed: bool = False) -> Answer | None:
    """The datagram as one MAVLink 2 HIL_ACTUATOR_CONTROLS with a valid CRC (the autopilot's usual answer),
    without pymavlink's parser; None for anything else (then pymavlink parses it). ``signed``: the frame must
    carry a signature block (not checked here) instead of none."""
    n = len(data)
    sig = S.SIGNATURE_BLOCK_LEN if signed else 0
    if (
        n < FRAME_OVERHEAD
        or data[0] != MAGIC_V2
        or n != FRAME_OVERHEAD + data[1] + sig
        or data[2] != (1 if signed else 0)  # incompat flags: signed or not, as expected
        or data[7] != _MSG_ACTUATORS
        or data[8] != 0
        or data[9] != 0
        or data[1] > _ACTUATORS_LEN
    ):
        return None
    c = n - sig  # the end of the CRC
    if crc16(data[1 : c - 2] + _ACTUATORS_CRC_EXTRA) != data[c - 2] | (data[c - 1] << 8):
        return None
    payload = data[HEADER_LEN_V2 : c - 2]
    payload += bytes(_ACTUATORS_LEN - len(payload))  # MAVLink 2 trailing-zero truncation
    t, flags, c0, c1, c2, c3 = _ACTUATORS_HEAD.unpack_from(payload)
    return Answer(t, flags, payload[80], (c0, c1, c2, c3), data[5])


def motor_cmd_from(msg) -> np.ndarray:
    """motors 1..4 command 0..1 of a HIL_ACTUATOR_CONTROLS: 0 unless armed; NaN → 0; clipped to [0, 1]."""
    if not msg.mode & _ARMED:
        return np.zeros(4)
    c0, c1, c2, c3 = msg.controls[:4]
    # NaN > 0 is False; unrolled (this runs every lockstep step: 0.9 us against 1.9-3.0 us for a comprehension)
    return np.array((
        (c0 if c0 < 1.0 else 1.0) if c0 > 0.0 else 0.0,
        (c1 if c1 < 1.0 else 1.0) if c1 > 0.0 else 0.0,
        (c2 if c2 < 1.0 else 1.0) if c2 > 0.0 else 0.0,
        (c3 if c3 < 1.0 else 1.0) if c3 > 0.0 else 0.0,
    ))


def open_hil_socket(port: int, host: str = LOCALHOST) -> socket.socket:
    """The simulator's HIL socket, bound on ``host`` (127.0.0.1 unless the user asks) :``port`` (OSError with the
    address if taken)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise OSError(e.errno, f"cannot bind udp {host}:{port}: {e.strerror}") from None
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    report_refusals(sock)  # elsewhere than Linux the lost timeout alone applies
    return sock


class HilSocket:
    """The HIL socket's traffic: the set in flight (:attr:`frames`) out to the peer, its answers in.

    ``stats`` gets the send, decode and error counters; ``hold_start`` only words the first "heard" line.
    """

    def __init__(
        self,
        sock: socket.socket,
        sysid: int,
        compid: int,
        stats: HilStats,
        log: Callable[[str], None],
        clock: Callable[[], float] = time.perf_counter,
        hold_start: bool = False,
        signer: S.LinkSigner | None = None,
    ):
        self.sock = sock
        sock.setblocking(False)  # waits are poll()/select() calls, so that a poll needs no mode switch
        report_refusals(sock)
        self._poller = select.poll()  # for polling without taking the socket's queue lock
        self._poller.register(sock, select.POLLIN)
        self._socks = [sock]
        self.stats = stats
        self.log = log
        self.clock = clock
        self._hold_start = hold_start
        self.rx = new_codec(sysid, compid)  # no pymavlink signing: frames are checked by self.signer
        self.signer = signer
        self.autopilot_ids = (sysid, AUTOPILOT_COMPID)
        self.peer: tuple[str, int] | None = None
        self.peer_heard_s = -1e9  # wall time of the peer's last authentic frame
        self.in_lockstep = False  # set by the lockstep: the peer then moves only when it has gone quiet
        self.foreign = 0  # frames ignored: unknown ids, other senders, or answers from an address not the peer
        self.refused = dict.fromkeys(S.VERDICTS[1:], 0)  # signing: frames refused, by reason
        self.frames: list[bytes] = []  # the set in flight: sent, and resent as is
        self.refused_since: float | None = None  # wall time the peer's port was first reported closed
        self.warn_port_closed = False  # in lockstep: say so when the peer's port closes
        self.commands: list = []  # COMMAND_INT from the peer, for the loop (HilSimulator) to answer

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    @property
    def host(self) -> str:
        """The address bound (127.0.0.1 unless --bind said otherwise)."""
        return self.sock.getsockname()[0]

    def send_set(self) -> None:
        """Send :attr:`frames` to the peer (send errors counted, never raised)."""
        c0 = self.clock()
        sock, peer = self.sock, self.peer
        for buf in self.frames:
            try:
                sock.sendto(buf, peer)
            except ConnectionRefusedError:  # ICMP port unreachable from an earlier send: the peer is gone
                self.stats.send_errors += 1
                self._port_closed()
            except OSError:
                self.stats.send_errors += 1
        self.stats.send_s += self.clock() - c0

    def send_frame(self, buf: bytes) -> None:
        """One frame to the peer (a COMMAND_ACK), outside the set; errors counted, never raised."""
        if self.peer is None:
            return
        try:
            self.sock.sendto(buf, self.peer)
        except OSError:
            self.stats.send_errors += 1

    def resend_set(self) -> None:
        """Send :attr:`frames` again; signed frames get fresh timestamps (the same bytes would be a replay)."""
        if self.signer is not None:
            self.frames = [S.resign(f, self.signer) for f in self.frames]
        self.send_set()

    def recv(self, timeout_s: float, spin_s: float = 0.0) -> list[Answer]:
        """The HIL_ACTUATOR_CONTROLS of the next datagram within ``timeout_s`` ([] if none), polling the first
        ``spin_s`` of the wait; any valid MAVLink datagram teaches the peer, messages of other types are counted."""
        got = self._recv_datagram(max(timeout_s, 0.0), spin_s)
        if got is None:
            return []
        data, addr = got
        c0 = self.clock()
        signer = self.signer
        a = fast_answer(data, signer is not None)
        if a is not None and data[6] == AUTOPILOT_COMPID and a.src_system == self.autopilot_ids[0]:
            if signer is not None and not self._accepted(data):
                a = None
            answers = [] if a is None else [a]
            authentic = a is not None
        else:  # anything else: pymavlink, with its bad-packet accounting
            msgs, bad = decode_datagram(self.rx, data)
            self.stats.bad_packets += bad
            msgs = [m for m in msgs if self._authentic(m)]
            answers = [Answer.of(m) for m in msgs if m.get_msgId() == _MSG_ACTUATORS]
            commands = [m for m in msgs if m.get_msgId() == _MSG_COMMAND_INT]
            if commands and addr == self.peer and len(self.commands) < MAX_COMMANDS:
                self.commands.extend(commands[: MAX_COMMANDS - len(self.commands)])
            self.stats.other_messages += len(msgs) - len(answers) - len(commands)
            authentic = any(m.get_msgId() in _PEER_KINDS for m in msgs)
        self.stats.decode_s += self.clock() - c0
        if addr == self.peer:
            if authentic:
                self._heard(addr)
            return answers
        if authentic and self._may_move(c0):
            self._heard(addr)
            return answers
        self.foreign += len(answers)  # an answer from elsewhere: never applied
        return []

    def _accepted(self, frame) -> bool:
        """The signer's verdict on ``frame`` is ACCEPTED (else the refusal is counted)."""
        verdict = self.signer.check(frame)
        if verdict == S.ACCEPTED:
            return True
        self.refused[S.VERDICTS[verdict]] += 1
        return False

    def _authentic(self, m) -> bool:
        """A pymavlink-decoded message from the expected autopilot: known id (so CRC-checked), its ids, and
        correctly signed when signing is on."""
        if type(m) is mavlink.MAVLink_unknown or (m.get_srcSystem(), m.get_srcComponent()) != self.autopilot_ids:
            self.foreign += 1
            return False
        return self.signer is None or self._accepted(m.get_msgbuf())

    def _may_move(self, now: float) -> bool:
        """Whether an authentic frame from an address that is not the peer may make that address the peer."""
        if self.peer is None or not self.in_lockstep:
            return True
        return now - self.peer_heard_s >= PEER_MOVE_AFTER_S or self.refused_since is not None

    def _recv_datagram(self, timeout_s: float, spin_s: float) -> tuple[bytes, tuple] | None:
        """The next datagram and its sender within ``timeout_s`` (None if none), polling the first
        ``spin_s`` of it."""
        try:  # an answer already there costs no poll or select()
            return self.sock.recvfrom(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            pass
        except ConnectionRefusedError:  # reported for a datagram we sent to a closed port: nothing to read
            self._port_closed()
            return None
        except OSError:
            return None
        if spin_s > timeout_s:
            spin_s = timeout_s
        sleep_s = timeout_s - spin_s
        if spin_s <= 0.0 and sleep_s <= 0.0:
            return None  # the recvfrom above was the look
        try:
            if not wait_readable(self._poller, self._socks, spin_s, sleep_s):
                return None
        except InterruptedError:
            return None
        return self._recv_ready()

    def _recv_ready(self) -> tuple[bytes, tuple] | None:
        """recvfrom on the socket that was just reported readable."""
        try:
            return self.sock.recvfrom(RECV_BYTES)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):  # readable for an error entry only
            self._port_closed()
            return None
        except OSError:
            return None

    def _heard(self, addr: tuple[str, int]) -> None:
        """An authentic frame from ``addr``: the peer (and its port is open)."""
        self.peer_heard_s = self.clock()
        if addr != self.peer:
            if self.peer is None:
                self.log(
                    f"autopilot heard from {addr[0]}:{addr[1]} (system {self.autopilot_ids[0]}); "
                    + ("holding t=0 until its first HIL_ACTUATOR_CONTROLS" if self._hold_start
                       else "free-running until its first HIL_ACTUATOR_CONTROLS")
                )
            else:
                self.log(f"autopilot address changed {self.peer[0]}:{self.peer[1]} -> {addr[0]}:{addr[1]}")
            self.peer = addr
        self.refused_since = None

    def _port_closed(self) -> None:
        """The kernel reported a datagram refused (ICMP port unreachable): if it was the autopilot's, note
        since when its port is closed."""
        if self._drain_port_errors() and self.refused_since is None:
            self.refused_since = self.clock()
            if self.warn_port_closed and self.peer is not None:
                self.log(
                    f"the autopilot's port {self.peer[0]}:{self.peer[1]} is closed (ICMP port unreachable): "
                    f"it is lost unless it answers within {PORT_CLOSED_LOST_S:g} s"
                )

    def _drain_port_errors(self) -> bool:
        """Empty the socket's error queue (else it stays readable for poll); True if an entry was about a
        datagram to the peer (or the queue cannot be read: then trust the error)."""
        refused = refused_destinations(self.sock)
        return refused is None or self.peer in refused

