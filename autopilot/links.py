"""GCS-facing MAVLink links: thin UDP plumbing, one socket and one sequence counter per link.

A :class:`UdpLink` binds a local port (PX4 SITL: 18570+N for the GCS link, 14580+N for the API link) and sends
to its configured remotes (QGC's 14550, MAVSDK's 14540+N) *and* to every peer that has talked to it (learned
from the source address of valid MAVLink packets, forgotten after :data:`PEER_TIMEOUT_S` of silence). Replies
go from the same socket, so clients that learn the vehicle's address keep working (docs/mavlink.md).

Sending (docs/mavlink.md#links-and-peer-addressing): with ``batch_s`` > 0 the frames broadcast to the link's
destinations (streams, heartbeats, STATUSTEXT) are gathered per destination into datagrams of at most
:data:`DATAGRAM_MAX` bytes, as ArduPilot SITL sends; a batch goes out when it is full, when its oldest frame is
``batch_s`` old (:meth:`UdpLink.flush_due`, called by the loop) or when :meth:`UdpLink.flush_batches` is called
(the loop does before it sleeps). A reply to one peer leaves at once, in a datagram of its own, after what was
batched before it. With
``batch_s`` = 0 (the default here; the autopilot's ``--mavlink-batch-ms 0``) every frame is its own datagram, as
PX4 sends. Every MAVLink receiver the vehicle serves parses all the frames of a datagram (pymavlink, MAVSDK,
QGC, MAVProxy).

Destinations nobody listens on (docs/mavlink.md#links-and-peer-addressing): on Linux the kernel reports a datagram
refused by its destination (ICMP port unreachable, ``IP_RECVERR``; on loopback before the ``sendto`` returns).
Such a destination is *closed* (:attr:`UdpLink.closed`): the streams are neither built nor sent for it (the
scheduler asks :meth:`UdpLink.stream_destinations`), everything else still goes there — HEARTBEAT (1 Hz of
simulated time and of wall time), STATUSTEXT, events — and the first of those not refused, or a frame from that
address, opens it again. A GCS that starts listening on QGC's 14550 or MAVSDK's 14540 after the vehicle gets its
heartbeat and then its streams within one simulated second; before that it heard nothing anyway. The onboard
streams are ~280 frames a simulated second: most of the vehicle's outbound work when nothing listens on 14540.

Datagrams are parsed one at a time (:func:`quadsil_common.udp.decode_datagram`); a datagram that does not decode
is counted (:attr:`UdpLink.bad_packets`) and ignored. Socket errors (e.g. ECONNREFUSED from a remote nobody
listens on yet) are counted and ignored.

Peers: pymavlink hands back a frame of an unknown message id before checking its CRC, so such frames are
counted (:attr:`UdpLink.unknown_messages`) and dropped; a peer is learned only from a CRC-checked frame of a
known message (and, with signing, a correctly signed one). The table holds :data:`MAX_PEERS`; when it is full
a new address is refused (:attr:`UdpLink.peers_refused`), so a flood of spoofed source ports cannot evict the
learned ground stations (the oldest active peers stay until they fall silent for :data:`PEER_TIMEOUT_S`).

Signing (opt-in, ``signing=``; docs/security.md#signing): every frame sent is signed; an inbound frame that is
unsigned, wrongly signed, replayed or MAVLink 1 is refused and counted (:attr:`UdpLink.refused`), except an
unsigned HEARTBEAT (:data:`UNSIGNED_ACCEPTED`, as PX4 v1.18), which is delivered but teaches no peer. Accepted
signed messages say so (``msg.get_signed()``). SETUP_SIGNING is handled here, never dispatched: accepted only
on a signed link, addressed to this vehicle, with a non-zero key, and never while ``armed()``.
"""

from __future__ import annotations

import errno
import socket
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from quadsil_common import signing as S
from quadsil_common.fastmav import FramePacker, pack_message
from quadsil_common.mav import mavlink, new_codec
from quadsil_common.ports import LOCALHOST
from quadsil_common.udp import RECV_BYTES, decode_datagram, refused_destinations, report_refusals

PEER_TIMEOUT_S = 15.0  # wall clock
# Frames batched into one datagram, at most (a MAVLink 2 frame is ≤ 280 bytes): below a 1500-byte Ethernet MTU,
# so a GCS on another host gets no IP fragments.
DATAGRAM_MAX = 1400
MAX_PEERS = 16
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT})  # PX4 v1.18 (docs/security.md#signing)
_SETUP_SIGNING = mavlink.MAVLINK_MSG_ID_SETUP_SIGNING
_UNKNOWN = mavlink.MAVLink_unknown

Addr = tuple[str, int]


class _Streams:
    """The destination of a stream frame: every destination of the link that listens
    (:meth:`UdpLink.stream_destinations`)."""

    __slots__ = ()

    def __repr__(self) -> str:
        return "STREAM"


STREAM = _Streams()


def parse_addr(text: str | int, default_host: str = LOCALHOST) -> Addr:
    """``"PORT"``, ``"HOST:PORT"`` (or an int) → ``(host, port)``."""
    text = str(text).strip()
    host, _, port = text.rpartition(":")
    host = host or default_host
    p = int(port)
    if not 0 < p < 65536:
        raise ValueError(f"port out of range: {text!r}")
    return host, p


@dataclass
class Peer:
    addr: Addr
    last_seen_s: float
    sysid: int = 0
    compid: int = 0


class UdpLink:
    """One MAVLink 2 link over UDP (non-blocking).

    ``signing``: a :class:`~quadsil_common.signing.Signing` shared by the links of the vehicle (None: unsigned),
    ``link_id`` this link's id in the signature; ``armed()`` gates SETUP_SIGNING.
    """

    def __init__(
        self, name: str, bind: Addr, remotes: list[Addr], sysid: int, compid: int, clock=time.monotonic,
        signing: S.Signing | None = None, link_id: int = 0, armed: Callable[[], bool] = lambda: False,
        batch_s: float = 0.0,
    ):
        self.name = name
        self.batch_s = batch_s
        self._batch: dict[Addr, list] = {}  # destination -> [frames not sent yet, how many] (batch_s > 0)
        self.batch_since: float | None = None  # when the oldest frame batched now was queued
        self.sysid, self.compid = sysid, compid
        self.clock = clock
        self.armed = armed
        self.signer = signing.for_link(link_id) if signing is not None else None
        self.codec = new_codec(sysid, compid)  # sender: one sequence counter per link
        self._packers: dict[int, FramePacker] = {}  # send_wire's, per message id
        self.parser = new_codec(sysid, compid)  # no pymavlink signing: frames are checked by self.signer
        self.remotes = list(remotes)
        self.peers: dict[Addr, Peer] = {}
        self._destinations: list[Addr] | None = None  # cache of destinations(); None after a peer change
        self._listening: list[Addr] | None = None  # cache of stream_destinations(); None after a change
        self.closed: set[Addr] = set()  # destinations whose port the kernel reported closed (nobody listens)
        self.closed_events = 0  # destinations found closed (each time one was open before)
        self._told: set[tuple[Addr, bool]] = set()  # (address, closed) transitions already logged
        self.bad_packets = 0
        self.send_errors = 0
        self.rx_packets = 0
        self.tx_packets = 0  # datagrams sent
        self.tx_frames = 0  # MAVLink frames sent (a datagram carries one or, batched, several)
        self.unknown_messages = 0  # frames of message ids we do not know (their CRC cannot be checked)
        self.peers_refused = 0  # new addresses not learned because the table was full
        self.refused = dict.fromkeys(S.VERDICTS[1:], 0)  # signing: frames refused, by reason
        self.unsigned_accepted = 0  # signing: unsigned HEARTBEATs delivered
        self.setup_signing_refused = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise OSError(e.errno, f"cannot bind the {name} link on {bind[0]}:{bind[1]}: {e.strerror}") from e
        self.sock.setblocking(False)
        self.local_addr: Addr = self.sock.getsockname()
        self.reports_refusals = report_refusals(self.sock)  # else (not Linux) every destination counts as open

    def fileno(self) -> int:
        return self.sock.fileno()

    def close(self) -> None:
        self.flush_batches()
        if self.signer is not None:
            self.signer.signing.persist()  # at exit: a restart starts after every timestamp used
        self.sock.close()

    # --- receive -----------------------------------------------------------------------------------------
    def receive(self, max_datagrams: int = 256) -> list[tuple[object, Addr]]:
        """Every decodable message waiting on the socket, with its source address."""
        out = []
        for _ in range(max_datagrams):
            try:
                data, addr = self.sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                break
            except ConnectionRefusedError:  # an earlier datagram refused by its destination: not our input
                # Read the error queue now, else poll() keeps reporting the socket ready. Every call that takes
                # the pending error (this one, a sendto in _sendto) reads the queue, so none is left behind.
                self._refusals()
                continue
            except OSError as e:  # EHOSTUNREACH etc. from an earlier sendto: not our input
                if e.errno not in (errno.EHOSTUNREACH, errno.ENETUNREACH):
                    self.send_errors += 1
                continue
            msgs, bad = decode_datagram(self.parser, data)
            self.bad_packets += bad
            now = self.clock()
            for m in msgs:
                if type(m) is _UNKNOWN:
                    self.unknown_messages += 1  # not CRC-checked: never delivered, never a peer
                    continue
                src_sys, src_comp = m.get_srcSystem(), m.get_srcComponent()
                if src_sys == self.sysid and src_comp == self.compid:
                    continue  # our own packet looped back
                learn = True
                if self.signer is not None:
                    verdict = self.signer.check(m.get_msgbuf())
                    if verdict == S.ACCEPTED:
                        m._signed, m._link_id = True, m.get_msgbuf()[-13]
                    elif verdict == S.UNSIGNED and m.get_msgId() in UNSIGNED_ACCEPTED:
                        self.unsigned_accepted += 1
                        learn = False
                    else:
                        self.refused[S.VERDICTS[verdict]] += 1
                        continue
                self.rx_packets += 1
                if learn:
                    self._learn(addr, now, src_sys, src_comp)
                if m.get_msgId() == _SETUP_SIGNING:
                    self._setup_signing(m, addr)
                    continue
                out.append((m, addr))
        return out

    def _setup_signing(self, m, addr: Addr) -> None:
        """SETUP_SIGNING (docs/security.md#signing): a new key for the vehicle's links, or a refusal said in a
        STATUSTEXT to the sender; never dispatched, never forwarded."""
        if m.target_system != self.sysid or m.target_component not in (0, self.compid):
            return  # not for us: ignored silently, as any message addressed elsewhere
        key = bytes(m.secret_key)
        why = detail = None  # the STATUSTEXT's reason (≤ 50 characters in all), and more for the log
        if self.signer is None:
            why, detail = "link not signed", "start with --signing-key FILE"
        elif self.armed():
            why = "armed"
        elif key == bytes(len(key)):
            why, detail = "all-zero key", "it would turn signing off: restart without --signing-key instead"
        else:
            try:
                self.signer.signing.change_key(key, int(m.initial_timestamp))
            except (OSError, ValueError) as e:
                why, detail = "cannot store the key", str(getattr(e, "strerror", None) or e)
        if why is not None:
            self.setup_signing_refused += 1
            text, sev = f"SETUP_SIGNING refused: {why}", mavlink.MAV_SEVERITY_WARNING
        else:
            text, sev = "signing key changed (SETUP_SIGNING)", mavlink.MAV_SEVERITY_NOTICE
        more = f" ({detail})" if detail else ""
        print(f"autopilot: {self.name} link: {text}{more} from {addr[0]}:{addr[1]}", file=sys.stderr, flush=True)
        self.send(mavlink.MAVLink_statustext_message(sev, text.encode(), 0, 0), to=addr)

    def _learn(self, addr: Addr, now: float, sysid: int, compid: int) -> None:
        p = self.peers.get(addr)
        if p is None:
            if len(self.peers) >= MAX_PEERS:
                self.expire_peers()
            if len(self.peers) >= MAX_PEERS:
                self.peers_refused += 1  # keep the peers we have: a flood of new ports cannot evict them
                return
            p = self.peers[addr] = Peer(addr, now)
            self._destinations = self._listening = None
        if addr in self.closed:
            self._opened(addr)  # it talks: it listens
        p.last_seen_s, p.sysid, p.compid = now, sysid, compid

    def expire_peers(self) -> None:
        now = self.clock()
        for addr in [a for a, p in self.peers.items() if now - p.last_seen_s > PEER_TIMEOUT_S]:
            del self.peers[addr]
            self._destinations = self._listening = None
            if addr not in self.remotes:
                self.closed.discard(addr)

    # --- send -----------------------------------------------------------------------------------------------
    def destinations(self) -> list[Addr]:
        """Remotes and learned peers, each once (cached: telemetry asks for it with every message)."""
        d = self._destinations
        if d is None:
            seen = dict.fromkeys(self.remotes)
            seen.update(dict.fromkeys(self.peers))
            d = self._destinations = list(seen)
        return d

    def stream_destinations(self) -> list[Addr]:
        """The destinations that are not :attr:`closed`: where stream frames go (cached)."""
        d = self._listening
        if d is None:
            d = self._listening = [a for a in self.destinations() if a not in self.closed]
        return d

    def pack(self, msg) -> bytes:
        buf = pack_message(msg, self.codec, self.signer)  # = msg.pack(self.codec), a few µs cheaper
        self.codec.seq = (self.codec.seq + 1) % 256
        return buf

    def send(self, msg, to=None) -> None:
        """Send to one address (a reply: at once), to every destination of the link (``to`` None: remotes and
        learned peers) or, a stream frame (``to`` :data:`STREAM`), to those that listen; batched with
        ``batch_s``."""
        self._send_frame(self.pack(msg), to)

    def send_wire(self, cls, values: tuple, to=None) -> None:
        """Send message class ``cls`` from its field values in wire order (arrays flattened), to ``to`` as
        :meth:`send`: packed straight into the frame, the bytes ``cls(...).pack(codec)`` would make (signed when
        the link is)."""
        p = self._packers.get(cls.id)
        if p is None:
            p = self._packers[cls.id] = FramePacker(cls, self.codec, signer=self.signer)
        self._send_frame(p.pack(*values), to)  # counts codec.seq, as pack() does

    def _send_frame(self, buf: bytes, to) -> None:
        if to is None or to is STREAM:
            for addr in self.destinations() if to is None else self.stream_destinations():
                self._queue(buf, addr)
        else:
            self.flush_batches()  # what was batched (for ``to`` too) goes first: the order per destination holds
            self._sendto(buf, to, 1)

    def _queue(self, buf: bytes, addr: Addr) -> None:
        """One frame for ``addr``: sent now (``batch_s`` = 0) or added to its batch (a full batch goes first)."""
        if self.batch_s <= 0.0:
            self._sendto(buf, addr, 1)
            return
        batch = self._batch.get(addr)
        if batch is None:
            self._batch[addr] = [bytearray(buf), 1]
            if self.batch_since is None:
                self.batch_since = self.clock()
            return
        data = batch[0]
        if len(data) + len(buf) > DATAGRAM_MAX:
            self._sendto(data, addr, batch[1])
            data.clear()
            batch[1] = 0
        data += buf
        batch[1] += 1

    def flush_batches(self) -> None:
        """Send every batch now."""
        if not self._batch:
            return
        batches, self._batch, self.batch_since = self._batch, {}, None
        for addr, (data, frames) in batches.items():
            self._sendto(data, addr, frames)

    def flush_due(self, now: float) -> None:
        """Send the batches when the oldest frame in them has waited ``batch_s`` (``now``: this link's clock)."""
        since = self.batch_since
        if since is not None and now - since >= self.batch_s:
            self.flush_batches()

    def _sendto(self, buf, addr: Addr, frames: int) -> None:
        sock = self.sock
        try:
            try:
                sock.sendto(buf, addr)
            except ConnectionRefusedError:
                # An earlier datagram's refusal, reported on this call, which sent nothing: read it, send again.
                self._refusals()
                sock.sendto(buf, addr)
            self.tx_packets += 1
            self.tx_frames += frames
        except (BlockingIOError, InterruptedError):
            self.send_errors += 1  # socket buffer full: drop (telemetry), the GCS retries commands
        except OSError as e:
            self.send_errors += 1
            if e.errno not in (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH):
                print(f"autopilot: {self.name} link: send to {addr}: {e}", file=sys.stderr)
        else:
            if addr in self.closed:  # a frame to a closed destination: refused at once, or it listens now
                if addr not in self._refusals():
                    self._opened(addr)

    def _refusals(self) -> list[Addr]:
        """Read the kernel's refusals: each destination of the link named there is closed (nobody listens)."""
        refused = refused_destinations(self.sock) or []
        for addr in refused:
            if addr not in self.closed and (addr in self.remotes or addr in self.peers):
                self.closed.add(addr)
                self.closed_events += 1
                self._listening = None
                self._tell(addr, True, "nothing listens there (port unreachable): streams paused, heartbeats go on")
        return refused

    def _opened(self, addr: Addr) -> None:
        self.closed.discard(addr)
        self._listening = None
        self._tell(addr, False, "listens: streams resumed")

    def _tell(self, addr: Addr, closed: bool, what: str) -> None:
        """The first time an address closes, and the first time it opens again: a line on stderr."""
        if (addr, closed) not in self._told:
            self._told.add((addr, closed))
            print(f"autopilot: {self.name} link: {addr[0]}:{addr[1]} {what}", file=sys.stderr, flush=True)

    def __repr__(self) -> str:
        return f"UdpLink({self.name}, {self.local_addr} -> {self.remotes})"
