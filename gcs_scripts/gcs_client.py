"""The ground-station client on pymavlink: connection, commands, modes, parameters and missions to one vehicle.

    with GcsClient("udpin:127.0.0.1:14540", tlog_path="flight.tlog") as gcs:
        gcs.connect()                                   # the first compid-1 vehicle HEARTBEAT
        gcs.param_set("CTRL_TYPE", 0, INT32)            # echo checked
        result = gcs.upload_mission(items)              # MAV_MISSION_RESULT of the final MISSION_ACK
        gcs.arm()                                       # raises CommandFailed with the STATUSTEXT reason
        gcs.command(mavlink.MAV_CMD_MISSION_START, 0, 0)

Protocol choices (the vehicle's side of each is in docs/mavlink.md, section named in brackets):

- MAVLink 2 from the first packet (:mod:`quadsil_common.mav`), source 255/190 like a MAVSDK-style GCS, a GCS
  HEARTBEAT once a second so the vehicle counts us as its ground station [Heartbeat and identity].
- The target is the first HEARTBEAT from component 1 (``MAV_COMP_ID_AUTOPILOT1``) of a vehicle type (or of
  ``target_system`` when given); GCS, gimbal and onboard heartbeats are ignored, as pymavlink does.
- Commands [Commands and COMMAND_ACK]: COMMAND_LONG to the target, wait for the COMMAND_ACK of that command
  addressed to us; re-send after ``timeout_s`` up to ``retries`` times (the vehicle ACKs every copy, handlers
  are idempotent).
- Modes [PX4 custom modes]: PX4 style, ``DO_SET_MODE(param1 = CUSTOM_MODE_ENABLED, param2 = main, param3 =
  sub)``, then the next HEARTBEAT must show ``custom_mode = (sub << 24) | (main << 16)``.
- Parameters [Parameter protocol]: PARAM_SET with INT32 byte-wise or REAL32, then the broadcast PARAM_VALUE
  echo must carry the same name, type and value; a PARAM_ERROR or a different echoed value is an error with
  the vehicle's STATUSTEXT reason.
- Mission upload [Mission protocol, Upload]: :mod:`gcs_scripts.mission_upload`.
- Every message received is appended to the ``.tlog`` (pymavlink's format: 8-byte big-endian µs wall time +
  the raw packet; ``mavutil.mavlink_connection(path)`` reads it back).
- :attr:`GcsClient.decode`: the message types :meth:`recv` decodes and returns (with :data:`ALWAYS_DECODED`, and a
  :meth:`wait_for`'s ``types`` while it waits); None (the default) decodes every one. Over UDP the others are only
  located and CRC-checked (:mod:`quadsil_common.mavframes`): counted in ``received`` and written to the .tlog byte
  for byte, as decoded ones are. ``fly`` decodes ~25 000 of a demo flight's ~54 000 messages: its main thread went
  from 4.7-5.7 to 3.6-4.8 CPU s per flight (measured per thread; a located frame costs ~1 µs, pymavlink's parse +
  decode + bookkeeping most of the ~90 µs a message the script spent before). A wanted message of an unsigned
  MAVLink 2 frame, its CRC checked there, is built by :func:`quadsil_common.fastmav.decode_frame` (the object
  pymavlink's decode makes, without its second CRC and signing checks; with signing set up on the connection,
  pymavlink decodes): the main thread went from 3.1-3.6 to 2.1-2.8 CPU s a demo flight (3 interleaved pairs).
  Over UDP each datagram is parsed on its own (no frame spans two datagrams).
- The vehicle is *lost* when no HEARTBEAT from the target arrived for ``lost_after_s`` (wall clock):
  :class:`VehicleLost` is raised from :meth:`recv`, so every wait in a script ends with a reason.
"""

from __future__ import annotations

import collections
import contextlib
import importlib
import math
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

from quadsil_common.fastmav import MessageLayout, decode_frame
from quadsil_common.mav import mavlink, mavutil
from quadsil_common.mavframes import crc_extras, field_offsets, payload_u32, source_system
from quadsil_common.mavframes import frames as mav_frames
from quadsil_common.udp import decode_datagram

M = mavlink
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = M.MAV_COMP_ID_MISSIONPLANNER  # 190, as MAVSDK's GCS
INT32 = M.MAV_PARAM_TYPE_INT32
REAL32 = M.MAV_PARAM_TYPE_REAL32
NOT_VEHICLES = frozenset(
    {M.MAV_TYPE_GCS, M.MAV_TYPE_GIMBAL, M.MAV_TYPE_ADSB, M.MAV_TYPE_ONBOARD_CONTROLLER}
)

# What the client's own bookkeeping reads (target, lost vehicle, landed state, STATUSTEXT, command answers): decoded
# whatever GcsClient.decode says.
ALWAYS_DECODED = frozenset({"HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "EXTENDED_SYS_STATE"})

# PX4 custom modes (main, sub): docs/mavlink.md, "PX4 custom modes"
PX4_MODES = {
    "MISSION": (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION),
    "LOITER": (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LOITER),
    "RTL": (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_RTL),
    "LAND": (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_LAND),
    "TAKEOFF": (mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_TAKEOFF),
}


def px4_custom_mode(main: int, sub: int) -> int:
    """The 32-bit HEARTBEAT.custom_mode of a PX4 (main, sub) mode."""
    return (int(sub) << 24) | (int(main) << 16)


def enum_name(enum: str, value: int) -> str:
    """``MAV_RESULT_DENIED`` for ``enum_name("MAV_RESULT", 2)``; the number when unknown."""
    entry = M.enums.get(enum, {}).get(int(value))
    return entry.name if entry is not None else f"{enum} {value}"


def encode_param(value: float, param_type: int) -> float:
    """PARAM_SET.param_value: INT32 byte-wise in the float (PX4), REAL32 as is."""
    if param_type == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(value)


def decode_param(raw: float, param_type: int) -> float:
    if param_type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


class GcsError(RuntimeError):
    """Something a script must stop for; the message is the reason, in words."""


class VehicleLost(GcsError):
    pass


class GcsTimeout(GcsError):
    pass


class CommandFailed(GcsError):
    def __init__(self, message: str, result: int | None = None):
        super().__init__(message)
        self.result = result


class ParamError(GcsError):
    pass


class MissionRejected(GcsError):
    def __init__(self, message: str, result: int):
        super().__init__(message)
        self.result = result


RECV_BUFFER_BYTES = 4 << 20  # the receive buffer asked for (see GcsClient.__init__)


class GcsClient:
    """One MAVLink connection to one vehicle; all reception goes through :meth:`recv`.

    ``listeners`` are called with every message received (after the client's own bookkeeping): scripts use
    them to record time series without owning the receive loop.
    """

    def __init__(
        self,
        url: str,
        *,
        target_system: int | None = None,
        tlog_path: str | Path | None = None,
        source_system: int = GCS_SYSTEM_ID,
        source_component: int = GCS_COMPONENT_ID,
        lost_after_s: float = 5.0,
    ):
        self.url = url
        try:
            self.conn = mavutil.mavlink_connection(
                url, source_system=source_system, source_component=source_component
            )
        except OSError as e:  # e.g. the udpin port is taken by another ground station
            raise GcsError(f"cannot open {url}: {e.strerror or e}") from e
        self.conn.mav.robust_parsing = True
        sock = getattr(self.conn, "port", None)  # the UDP socket of a udpin:/udpout: connection
        if isinstance(sock, socket.socket) and sock.type == socket.SOCK_DGRAM:
            # The vehicle streams ~280 messages a simulated second on the API link, ~5000 a wall second at 20x
            # real time: the default receive buffer (212 992 bytes: 256 small datagrams, ~46 ms of them, measured
            # on the development VM) overflows whenever this process
            # stalls that long (seen in a test process busy with a router restart: 12 position samples lost).
            # RECV_BUFFER_BYTES held 10 082 of them (~1.8 s at that rate); the kernel caps it at net.core.rmem_max.
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER_BYTES)
        self.source_system = source_system
        self.source_component = source_component
        self.target_system = target_system or 0
        self.target_component = M.MAV_COMP_ID_AUTOPILOT1
        self.lost_after_s = lost_after_s
        self.tlog_path = Path(tlog_path) if tlog_path is not None else None
        self._tlog = None
        if self.tlog_path is not None:
            self.tlog_path.parent.mkdir(parents=True, exist_ok=True)
            self._tlog = open(self.tlog_path, "wb")  # noqa: SIM115 - closed in close()
        self.listeners: list[Callable] = []
        self.heartbeat = None  # last HEARTBEAT of the target
        self.last_heartbeat_wall = None
        self.last_boot_ms: int | None = None  # latest time_boot_ms seen from the target (vehicle time)
        self.landed_state = M.MAV_LANDED_STATE_UNDEFINED
        self.statustexts: list[tuple[int, str]] = []
        self.latest: dict[str, object] = {}  # last message of each type from the target
        self.received = 0  # valid messages received, decoded or not
        self.bad_packets = 0  # UDP: frames pymavlink refused (decode_datagram's count, as the vehicle's links)
        self._last_gcs_heartbeat = 0.0
        # UDP: one datagram at a time from the socket, its frames located without decoding (module doc)
        self._udp = isinstance(self.conn, mavutil.mavudp)
        # the dialect the connection decodes with: pymavlink's current one (by default 'all'), not quadsil_common.mav's
        self._dialect = importlib.import_module(type(self.conn.mav).__module__)
        self._extras = crc_extras(self._dialect)
        self._boot_ms_at = field_offsets("time_boot_ms", self._dialect)  # read from frames left undecoded too
        # decoded, not yet returned by recv(): [message, the clock of undecoded frames that came after it, or None]
        self._ready: collections.deque = collections.deque()
        self._decode: frozenset[str] | None = None
        self._decode_ids: frozenset[int] | None = None
        self._layouts: dict[int, MessageLayout | None] = {}  # decode_frame's, per message id (None: pymavlink's)

    # --- life cycle -------------------------------------------------------------------------------------

    def __enter__(self) -> GcsClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        self.conn.close()

    # --- reception --------------------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self.heartbeat is not None

    @property
    def armed(self) -> bool:
        return bool(self.heartbeat is not None and self.heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def custom_mode(self) -> int | None:
        return None if self.heartbeat is None else int(self.heartbeat.custom_mode)

    @property
    def mode_name(self) -> str:
        if self.heartbeat is None:
            return "?"
        return mavutil.interpret_px4_mode(self.heartbeat.base_mode, self.heartbeat.custom_mode)

    def is_vehicle_heartbeat(self, msg) -> bool:
        if msg.get_srcComponent() != M.MAV_COMP_ID_AUTOPILOT1:
            return False
        if msg.type in NOT_VEHICLES or msg.autopilot == M.MAV_AUTOPILOT_INVALID:
            return False
        return self.target_system in (0, msg.get_srcSystem())

    def _send_gcs_heartbeat(self, now: float) -> None:
        if now - self._last_gcs_heartbeat >= 1.0:
            self._last_gcs_heartbeat = now
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE)

    @property
    def decode(self) -> frozenset[str] | None:
        """The message types :meth:`recv` decodes and returns besides :data:`ALWAYS_DECODED`; None: all."""
        return self._decode

    @decode.setter
    def decode(self, types: Iterable[str] | None) -> None:
        if types is None:
            self._decode = self._decode_ids = None
            return
        names = frozenset(types) | ALWAYS_DECODED
        known = self._dialect.mavlink_map
        ids = {msgid for msgid, cls in known.items() if cls.msgname in names}
        unknown = names - {known[i].msgname for i in ids}
        if unknown:
            raise ValueError(f"unknown message type(s): {', '.join(sorted(unknown))}")
        self._decode, self._decode_ids = names, frozenset(ids)
        # what was decoded before and is no longer wanted is dropped as if it had come now: its clock kept
        queued, self._ready = self._ready, collections.deque()
        for m, later in queued:
            if m.get_type() in names:
                self._ready.append([m, later])
            else:
                self._unwanted(m)
                if later is not None:
                    self._passed(later)

    @contextlib.contextmanager
    def decoding(self, types: Iterable[str] | None):
        """:attr:`decode` widened by ``types`` (None: every type) for the ``with`` block."""
        before = self._decode
        if before is not None:
            self.decode = None if types is None else before | frozenset(types)
        try:
            yield self
        finally:
            if before is not None:
                self.decode = before

    def recv(self, timeout_s: float = 0.1):
        """The next message (any sender; of the :attr:`decode` types) within ``timeout_s``, or None. Raises
        :class:`VehicleLost`."""
        now = time.monotonic()
        self._send_gcs_heartbeat(now)
        if self.connected and now - self.last_heartbeat_wall > self.lost_after_s:
            raise VehicleLost(
                f"vehicle lost: no HEARTBEAT from system {self.target_system} for {self.lost_after_s:g} s"
            )
        entry = self._next_udp(timeout_s) if self._udp else self._next_stream(timeout_s)
        if entry is None:
            return None
        self._deliver(*entry)
        return entry[0]

    def _deliver(self, msg, later: int | None = None) -> None:
        """The client's bookkeeping, then the listeners, for a message recv() returns; then ``later``, the clock
        of undecoded frames that followed it in its datagram."""
        self._track(msg)
        for listener in self.listeners:
            listener(msg)
        if later is not None:
            self.last_boot_ms = later

    def _log(self, raw) -> None:
        self.received += 1
        if self._tlog is not None:
            usec = int(time.time() * 1.0e6) & ~3
            self._tlog.write(struct.pack(">Q", usec) + raw)

    def _next_stream(self, timeout_s: float):
        """pymavlink's receive loop (TCP, serial, files): every message decoded, those not wanted not returned.
        A queue entry (see ``_ready``), or None."""
        deadline = time.monotonic() + timeout_s
        while True:
            msg = self.conn.recv_match(blocking=True, timeout=max(deadline - time.monotonic(), 0.0))
            if msg is None:
                return None
            if msg.get_type() == "BAD_DATA":
                continue
            self._log(msg.get_msgbuf())
            if self._decode is None or msg.get_type() in self._decode:
                return [msg, None]
            self._unwanted(msg)

    def _next_udp(self, timeout_s: float):
        """The next queue entry of a wanted message (see ``_ready``), or None, reading one datagram at a time
        (no frame spans two) with pymavlink's own ``mavudp.recv`` (it keeps whom a udpin connection answers)."""
        ready = self._ready
        if ready:
            return ready.popleft()
        conn = self.conn
        deadline = time.monotonic() + timeout_s
        while True:
            data = conn.recv()  # b"" (or "") when nothing is waiting, or after ECONNREFUSED
            if not data:
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                select.select([conn.port], [], [], remaining)
                continue
            self._datagram(data)
            if ready:
                return ready.popleft()
            if time.monotonic() >= deadline:
                return None

    def _datagram(self, data: bytes) -> None:
        """Log every valid message of one datagram; queue the wanted ones, decoded."""
        frames = mav_frames(data, self._extras)
        wanted = self._decode_ids
        if frames is None:  # not a clean sequence of valid frames: pymavlink parses it, and counts what is bad
            msgs, bad = decode_datagram(self.conn.mav, data)
            self.bad_packets += bad
            for m in msgs:
                self._log(m.get_msgbuf())
                if wanted is None or m.get_msgId() in wanted:
                    self.conn.post_message(m)
                    self._ready.append([m, None])
                else:
                    self._unwanted(m)
            return
        mav = self.conn.mav
        fast = mav.signing.secret_key is None and mav.signing.allow_unsigned_callback is None
        for start, end, msgid in frames:
            raw = data[start:end]
            self._log(raw)
            if wanted is None or msgid in wanted:
                # MAVLink 2 with no incompat flag (unsigned)
                lay = self._layout(msgid) if fast and data[start] == 0xFD and not data[start + 2] else None
                try:
                    # CRC checked by mav_frames, unsigned, no signing set up: what pymavlink's decode would build
                    m = decode_frame(lay, raw) if lay is not None else mav.decode(bytearray(raw))
                except Exception:  # noqa: BLE001 - e.g. a signature pymavlink refuses: a bad frame, never a crash
                    self.bad_packets += 1
                    continue
                self.conn.post_message(m)
                self._ready.append([m, None])
                continue
            offset = self._boot_ms_at.get(msgid)
            if offset is not None and self.target_system and source_system(data, start) == self.target_system:
                self._passed(payload_u32(data, start, offset))

    def _layout(self, msgid: int) -> MessageLayout | None:
        """decode_frame's layout of a message id, made once; None for a type it does not build (char fields:
        pymavlink decodes those)."""
        try:
            return self._layouts[msgid]
        except KeyError:
            pass
        try:
            lay = MessageLayout(self._dialect.mavlink_map[msgid])
        except ValueError:
            lay = None
        self._layouts[msgid] = lay
        return lay

    def _passed(self, boot_ms: int) -> None:
        """An undecoded message of the target carried ``boot_ms``: the vehicle's clock as if it had been decoded
        (:meth:`_track`), in order: after the messages of its datagram still queued."""
        if self._ready:
            self._ready[-1][1] = boot_ms
        else:
            self.last_boot_ms = boot_ms

    def _unwanted(self, msg) -> None:
        """A message pymavlink decoded that recv() will not return: only its clock counts (see :meth:`_passed`)."""
        t = getattr(msg, "time_boot_ms", None)
        if t is not None and self.target_system and msg.get_srcSystem() == self.target_system:
            self._passed(int(t))

    def _track(self, msg) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT" and self.is_vehicle_heartbeat(msg):
            if self.target_system == 0:
                self.target_system = msg.get_srcSystem()
            self.heartbeat = msg
            self.last_heartbeat_wall = time.monotonic()
        if self.target_system == 0 or msg.get_srcSystem() != self.target_system:
            return
        self.latest[mtype] = msg
        boot_ms = getattr(msg, "time_boot_ms", None)
        if boot_ms is not None:
            self.last_boot_ms = int(boot_ms)
        if mtype == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif mtype == "STATUSTEXT":
            self.statustexts.append((int(msg.severity), msg.text))

    def wait_for(self, predicate: Callable[[object], bool], timeout_s: float, what: str,
                 types: Iterable[str] | None = None):
        """The first message (from the target) with ``predicate(msg)`` true; GcsTimeout naming ``what``."""
        wanted = set(types) if types is not None else None
        deadline = time.monotonic() + timeout_s
        with self.decoding(wanted):
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise GcsTimeout(f"timeout after {timeout_s:g} s waiting for {what}")
                msg = self.recv(min(remaining, 0.2))
                if msg is None or msg.get_srcSystem() != self.target_system:
                    continue
                if wanted is not None and msg.get_type() not in wanted:
                    continue
                if predicate(msg):
                    return msg

    def connect(self, timeout_s: float = 30.0):
        """Wait for the first compid-1 vehicle HEARTBEAT (of ``target_system`` if set); returns it."""
        deadline = time.monotonic() + timeout_s
        while self.heartbeat is None:
            if time.monotonic() > deadline:
                who = f"system {self.target_system}" if self.target_system else "any vehicle"
                raise GcsTimeout(f"no HEARTBEAT from {who} (component 1) on {self.url} "
                                 f"within {timeout_s:g} s")
            self.recv(0.2)
        return self.heartbeat

    def statustexts_since(self, index: int) -> list[str]:
        return [text for _sev, text in self.statustexts[index:]]

    # --- sending ----------------------------------------------------------------------------------------

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def command(self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3,
                check: bool = True) -> int:
        """COMMAND_LONG ``command`` (param1..7, missing ones 0) and its COMMAND_ACK's MAV_RESULT.

        With ``check`` a result other than ACCEPTED raises :class:`CommandFailed` whose message carries the
        STATUSTEXT the vehicle sent with the refusal. No ACK after ``retries`` re-sends ⇒ :class:`GcsTimeout`.
        """
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        name = enum_name("MAV_CMD", command).replace("MAV_CMD_", "")
        texts_before = len(self.statustexts)
        for confirmation in range(retries + 1):
            self.conn.mav.command_long_send(
                self.target_system, self.target_component, command, confirmation, *p[:7]
            )
            try:
                ack = self.wait_for(
                    lambda m: m.command == command and m.target_system in (0, self.source_system)
                    and m.target_component in (0, self.source_component),
                    timeout_s, f"COMMAND_ACK of {name}", types=("COMMAND_ACK",),
                )
            except GcsTimeout:
                continue
            result = int(ack.result)
            if result == M.MAV_RESULT_IN_PROGRESS:
                ack = self.wait_for(lambda m: m.command == command and m.result != M.MAV_RESULT_IN_PROGRESS,
                                    10 * timeout_s, f"final COMMAND_ACK of {name}", types=("COMMAND_ACK",))
                result = int(ack.result)
            if check and result != M.MAV_RESULT_ACCEPTED:
                self.pump(0.3)  # the STATUSTEXT with the reason follows the ACK
                reasons = "; ".join(self.statustexts_since(texts_before)) or "no reason given"
                raise CommandFailed(f"{name} refused: {enum_name('MAV_RESULT', result)} ({reasons})", result)
            return result
        raise GcsTimeout(f"no COMMAND_ACK for {name} after {retries + 1} attempts of {timeout_s:g} s")

    def pump(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self.recv(max(0.0, min(0.05, end - time.monotonic())))

    def set_mode(self, name: str, timeout_s: float = 5.0) -> None:
        """PX4 mode ``name`` (key of :data:`PX4_MODES`) by DO_SET_MODE; returns once a HEARTBEAT shows it."""
        main, sub = PX4_MODES[name]
        self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)
        want = px4_custom_mode(main, sub)
        self.wait_for(lambda m: self.is_vehicle_heartbeat(m) and m.custom_mode == want, timeout_s,
                      f"a HEARTBEAT in mode {name}", types=("HEARTBEAT",))

    def arm(self, timeout_s: float = 5.0) -> None:
        """COMPONENT_ARM_DISARM(1); returns once a HEARTBEAT shows the armed bit."""
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        self.wait_for(lambda m: self.is_vehicle_heartbeat(m) and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
                      timeout_s, "a HEARTBEAT with the armed bit", types=("HEARTBEAT",))

    def disarm(self, timeout_s: float = 5.0) -> None:
        self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        self.wait_for(
            lambda m: self.is_vehicle_heartbeat(m) and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
            timeout_s, "a HEARTBEAT without the armed bit", types=("HEARTBEAT",))

    def set_message_interval(self, msg_id: int, rate_hz: float) -> int:
        """SET_MESSAGE_INTERVAL on this link; the MAV_RESULT (not checked: a refusal is not fatal)."""
        interval_us = -1 if rate_hz <= 0 else 1e6 / rate_hz
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, check=False)

    # --- parameters -------------------------------------------------------------------------------------

    def _param_answer(self, name: str, timeout_s: float):
        return self.wait_for(
            lambda m: (m.get_type() == "PARAM_VALUE" and m.param_id == name)
            or (m.get_type() == "PARAM_ERROR" and m.param_id == name
                and m.target_system in (0, self.source_system)),
            timeout_s, f"PARAM_VALUE {name}", types=("PARAM_VALUE", "PARAM_ERROR"))

    def param_get(self, name: str, timeout_s: float = 1.0, retries: int = 3) -> float:
        for _ in range(retries + 1):
            self.conn.mav.param_request_read_send(
                self.target_system, self.target_component, name.encode("ascii"), -1
            )
            try:
                msg = self._param_answer(name, timeout_s)
            except GcsTimeout:
                continue
            if msg.get_type() == "PARAM_ERROR":
                raise ParamError(f"parameter {name}: {enum_name('MAV_PARAM_ERROR', msg.error)}")
            return decode_param(msg.param_value, msg.param_type)
        raise GcsTimeout(f"no PARAM_VALUE for {name} after {retries + 1} requests")

    def param_set(self, name: str, value: float, param_type: int, timeout_s: float = 1.0,
                  retries: int = 3) -> float:
        """PARAM_SET and check the echo: same type and value, else :class:`ParamError` with the reason."""
        texts_before = len(self.statustexts)
        for _ in range(retries + 1):
            self.conn.mav.param_set_send(
                self.target_system, self.target_component, name.encode("ascii"),
                encode_param(value, param_type), param_type,
            )
            try:
                msg = self._param_answer(name, timeout_s)
            except GcsTimeout:
                continue
            if msg.get_type() == "PARAM_ERROR":
                self.pump(0.2)
                reason = ("; ".join(self.statustexts_since(texts_before))
                          or enum_name("MAV_PARAM_ERROR", msg.error))
                raise ParamError(f"PARAM_SET {name} = {value:g} refused: {reason}")
            if msg.param_type != param_type:
                raise ParamError(f"PARAM_SET {name}: echo has type "
                                 f"{enum_name('MAV_PARAM_TYPE', msg.param_type)}, "
                                 f"sent {enum_name('MAV_PARAM_TYPE', param_type)}")
            echoed = decode_param(msg.param_value, msg.param_type)
            if not math.isclose(echoed, float(value), rel_tol=1e-6, abs_tol=1e-6):
                self.pump(0.2)
                reason = "; ".join(self.statustexts_since(texts_before)) or "no reason given"
                raise ParamError(f"PARAM_SET {name} = {value:g}: vehicle kept {echoed:g} ({reason})")
            return echoed
        raise GcsTimeout(f"no PARAM_VALUE echo for {name} after {retries + 1} PARAM_SET")

    # --- missions ---------------------------------------------------------------------------------------

    def upload_mission(self, items: Sequence, mission_type: int = M.MAV_MISSION_TYPE_MISSION,
                       timeout_s: float = 5.0, count_retries: int = 5,
                       progress: Callable[[int, int], None] | None = None) -> int:
        """Upload ``items``; the MAV_MISSION_RESULT of the final MISSION_ACK (:func:`gcs_scripts.mission_upload.
        upload_mission`, which has the protocol)."""
        from gcs_scripts.mission_upload import upload_mission  # imported here: it uses this module's errors

        return upload_mission(self, items, mission_type=mission_type, timeout_s=timeout_s,
                              count_retries=count_retries, progress=progress)


def load_tlog(path: str | Path, types: Sequence[str] | None = None) -> list:
    """Every message of a .tlog (optionally only ``types``), read back with pymavlink."""
    log = mavutil.mavlink_connection(str(path))
    out = []
    try:
        while True:
            msg = log.recv_match(type=list(types) if types else None)
            if msg is None:
                return out
            if msg.get_type() != "BAD_DATA":
                out.append(msg)
    finally:
        log.close()
