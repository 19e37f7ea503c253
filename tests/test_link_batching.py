"""GCS/API datagram batching (autopilot.links, docs/mavlink.md#links-and-peer-addressing).

The oracles: pymavlink's own parser reads every datagram (a second implementation of MAVLink framing), and the
frames a link sends, in order per destination, must be exactly the frames it was given — nothing lost, nothing
reordered, whatever mix of broadcasts, replies, flushes and clock steps comes. The rules checked: a datagram is
a whole number of frames and at most DATAGRAM_MAX bytes; a reply leaves at once with what was batched before it;
no frame outlives ``batch_s`` past a ``flush_due``; ``tx_packets`` / ``tx_frames`` count what was sent.
"""

from __future__ import annotations

import socket
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.links import DATAGRAM_MAX, UdpLink
from quadsil_common.mav import mavlink as M
from quadsil_common.mav import new_codec
from quadsil_common.ports import LOCALHOST
from quadsil_common.udp import decode_datagram

BATCH_S = 0.005
REMOTE = (LOCALHOST, 14540)
PEER = (LOCALHOST, 40001)


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class RecordingSocket:
    """Stands in for the link's socket: every datagram sent, with its address and the clock when it left."""

    def __init__(self, clock: Clock) -> None:
        self.clock = clock
        self.sent: list[tuple[bytes, tuple, float]] = []

    def sendto(self, data, addr) -> int:
        self.sent.append((bytes(data), addr, self.clock.t))
        return len(data)

    def close(self) -> None:
        pass


def _link(clock: Clock, batch_s: float = BATCH_S) -> tuple[UdpLink, RecordingSocket]:
    link = UdpLink("api", (LOCALHOST, 0), [REMOTE], 1, 1, clock=clock, batch_s=batch_s)
    link.sock.close()
    rec = link.sock = RecordingSocket(clock)
    return link, rec


def _message(kind: int, k: int):
    """Messages of three sizes (a STATUSTEXT near the largest a stream sends), numbered by ``k``."""
    if kind == 0:
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, k, 0, 3)
    if kind == 1:
        return M.MAVLink_local_position_ned_message(k, 1.0, 2.0, -3.0, 0.1, 0.2, 0.3)
    return M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, f"message {k} ".ljust(50, "x").encode(), 0, 0)


def _frames_by_destination(sent):
    """(datagram sizes, frames as (msgid, seq)) per destination, every datagram parsed by pymavlink."""
    parser = new_codec(255, 190)
    out: dict = {}
    for data, addr, _t in sent:
        msgs, bad = decode_datagram(parser, data)
        assert bad == 0, f"a datagram that is not a whole number of valid frames: {data.hex()}"
        sizes, frames = out.setdefault(addr, ([], []))
        sizes.append(len(data))
        frames += [(m.get_msgId(), m.get_seq()) for m in msgs]
    return out


# One step: ("b", kind) broadcast, ("r", kind) reply to PEER, ("t", ms) clock step then flush_due, ("f",) flush.
STEP = st.one_of(
    st.tuples(st.just("b"), st.integers(0, 2)),
    st.tuples(st.just("r"), st.integers(0, 2)),
    st.tuples(st.just("t"), st.floats(0.0, 12.0)),
    st.tuples(st.just("f")),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(STEP, max_size=120), st.booleans())
def test_batches_deliver_every_frame_in_order_within_the_rules(steps, peer_learned):
    clock = Clock()
    link, rec = _link(clock)
    if peer_learned:  # a learned peer is a second broadcast destination
        link._learn(PEER, clock.t, 255, 190)
    expected: dict = {REMOTE: [], PEER: []}
    for k, step in enumerate(steps):
        op = step[0]
        if op in "br":
            msg = _message(step[1], k)
            seq = link.codec.seq
            if op == "b":
                link.send(msg)
                for addr in link.destinations():
                    expected[addr].append((type(msg).id, seq))
            else:
                link.send(msg, to=PEER)
                expected[PEER].append((type(msg).id, seq))
                assert link.batch_since is None and not link._batch, "a reply leaves at once, with the batches"
        elif op == "t":
            clock.t += step[1] / 1e3
            link.flush_due(clock.t)
        else:
            link.flush_batches()
        if link.batch_since is not None:
            assert clock.t - link.batch_since < BATCH_S or op != "t", "flush_due left a frame older than batch_s"
    link.close()  # sends what is still batched
    got = _frames_by_destination(rec.sent)
    for addr, frames in expected.items():
        sizes, sent_frames = got.get(addr, ([], []))
        assert sent_frames == frames
        assert all(n <= DATAGRAM_MAX for n in sizes)
    assert link.tx_packets == len(rec.sent)
    assert link.tx_frames == sum(len(f) for f in expected.values())


def test_a_full_batch_leaves_before_the_frame_that_would_overflow_it():
    clock = Clock()
    link, rec = _link(clock)
    n = 0
    while not rec.sent:
        link.send(_message(2, n))
        n += 1
    size = len(_message(2, 0).pack(new_codec(1, 1)))
    assert len(rec.sent[0][0]) == (DATAGRAM_MAX // size) * size  # as many whole frames as fit, then the next
    assert link.tx_frames == n - 1 and link.batch_since == clock.t


def test_without_batch_s_every_frame_is_its_own_datagram():
    clock = Clock()
    link, rec = _link(clock, batch_s=0.0)
    for k in range(5):
        link.send(_message(1, k))
    assert len(rec.sent) == 5 and link.batch_since is None
    assert [len(f) for _s, f in _frames_by_destination(rec.sent).values()] == [5]


def test_pymavlink_udpin_receives_every_batched_message_in_order():
    """A real socket pair: pymavlink's udpin connection (what scripts use) reads all frames of each datagram."""
    from pymavlink import mavutil

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind((LOCALHOST, 0))
    port = probe.getsockname()[1]
    probe.close()
    conn = mavutil.mavlink_connection(f"udpin:{LOCALHOST}:{port}", source_system=255, source_component=190)
    link = UdpLink("api", (LOCALHOST, 0), [(LOCALHOST, port)], 1, 1, batch_s=BATCH_S)
    try:
        for k in range(100):
            link.send(_message(1, k))
        link.flush_batches()
        assert link.tx_frames == 100 and link.tx_packets < 10  # ~36 LOCAL_POSITION_NED frames a datagram
        got = []
        deadline = time.monotonic() + 5.0
        while len(got) < 100 and time.monotonic() < deadline:
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.5)
            if m is not None:
                got.append(m.time_boot_ms)
        assert got == list(range(100))
    finally:
        link.close()
        conn.close()


@pytest.mark.slow
@pytest.mark.parametrize("batch_ms", ["5", "0"])
def test_vehicle_batches_streams_only_when_asked(vehicle_factory, batch_ms):
    """The autopilot process: its default (5 ms) puts several stream frames in a datagram; 0 sends one each.
    Both read by pymavlink with no bad frame."""
    args = () if batch_ms == "5" else ("--mavlink-batch-ms", "0")
    v = vehicle_factory(ap_args=args)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOCALHOST, v.api_remote))
    sock.settimeout(0.5)
    parser = new_codec(255, 190)
    per_datagram = []
    try:
        deadline = time.monotonic() + 20.0
        while sum(per_datagram) < 400 and time.monotonic() < deadline:
            try:
                data = sock.recv(65535)
            except TimeoutError:
                continue
            msgs, bad = decode_datagram(parser, data)
            assert bad == 0 and len(data) <= DATAGRAM_MAX
            per_datagram.append(len(msgs))
    finally:
        sock.close()
    assert sum(per_datagram) >= 400, "the vehicle's streams did not arrive"
    if batch_ms == "0":
        assert set(per_datagram) == {1}
    else:
        # Unpaced, 5 ms of wall time carries many stream frames: the median was 24 a datagram (max 31) in two
        # runs alone, 7 inside the full suite, where the loaded loop sleeps more often and sends before each
        # sleep. The bound is what tells batching from none (1): at least 2.
        assert sorted(per_datagram)[len(per_datagram) // 2] >= 2, per_datagram
