"""Destinations nobody listens on (autopilot.links, docs/mavlink.md#links-and-peer-addressing).

The kernel is the oracle: a destination port that is not bound refuses each datagram (ICMP port unreachable,
reported with IP_RECVERR). The rules checked, on real loopback sockets: a closed destination gets no stream frame
but every heartbeat and every other broadcast; a destination that listens gets every frame sent to it, exactly
once and in order, also the one whose ``sendto`` carried an earlier refusal; a listener that binds later gets the
streams from the first heartbeat on. Whatever the sequence of binds, unbinds and sends (hypothesis), nothing
raises and the socket's error queue is empty after the loop's receive (a pending entry keeps poll() ready: a
busy loop).
"""

from __future__ import annotations

import socket

from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.links import STREAM, UdpLink
from quadsil_common.mav import mavlink as M
from quadsil_common.mav import new_codec
from quadsil_common.ports import LOCALHOST
from quadsil_common.udp import decode_datagram, refused_destinations

HEARTBEAT = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0, 3)


def _closed_port() -> tuple[str, int]:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((LOCALHOST, 0))
    addr = s.getsockname()
    s.close()
    return addr


def _listen(addr) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(addr)
    s.setblocking(False)
    return s


def _received(sock: socket.socket) -> list[tuple[int, int]]:
    """(msgid, seq) of every frame waiting on ``sock``, parsed by pymavlink."""
    parser = new_codec(255, 190)
    out = []
    while True:
        try:
            data = sock.recv(65535)
        except BlockingIOError:
            return out
        msgs, bad = decode_datagram(parser, data)
        assert bad == 0
        out += [(m.get_msgId(), m.get_seq()) for m in msgs]


def _stream(link: UdpLink, k: int) -> None:
    link.send_wire(M.MAVLink_attitude_message, (k, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0), STREAM)


def test_a_closed_remote_gets_heartbeats_only_and_an_open_one_every_frame():
    open_rx = _listen((LOCALHOST, 0))
    closed = _closed_port()
    link = UdpLink("gcs", (LOCALHOST, 0), [closed, open_rx.getsockname()], 1, 1)
    try:
        assert link.reports_refusals, "Linux with IP_RECVERR: the platform quadsil runs on"
        for k in range(20):
            _stream(link, k)
        link.send(HEARTBEAT)
        got = _received(open_rx)
        # 21 frames, seq 0..20: the second frame's sendto reported the first one's refusal and sent nothing; it
        # was sent again, not lost, not doubled
        assert got == [(M.MAVLINK_MSG_ID_ATTITUDE, k) for k in range(20)] + [(M.MAVLINK_MSG_ID_HEARTBEAT, 20)]
        assert link.closed == {closed} and link.closed_events == 1
        assert link.stream_destinations() == [open_rx.getsockname()]
        # 1 stream frame (the first) and the heartbeat reached the closed port: 2 datagrams, 21 + 2 in all
        assert link.tx_packets == 23 and link.send_errors == 0
        assert refused_destinations(link.sock) == [], "every refusal read: the socket is not left readable"
    finally:
        link.close()
        open_rx.close()


def test_a_listener_that_binds_later_gets_the_streams_from_the_next_heartbeat_on():
    closed = _closed_port()
    link = UdpLink("api", (LOCALHOST, 0), [closed], 1, 1)
    rx = None
    try:
        _stream(link, 0)
        link.send(HEARTBEAT)  # refused: now known closed
        assert link.closed == {closed}
        rx = _listen(closed)
        for k in range(1, 5):
            _stream(link, k)  # still paused: nothing sent
        assert _received(rx) == []
        link.send(HEARTBEAT)  # the probe: not refused
        assert link.closed == set()
        for k in range(5, 8):
            _stream(link, k)
        seqs = [seq for _mid, seq in _received(rx)]
        assert seqs == [6, 7, 8, 9], "the heartbeat (seq 6), then every stream frame"
        rx.close()
        rx = None
        _stream(link, 8)
        _stream(link, 9)  # its sendto reads the refusal of the one before
        assert link.closed == {closed} and link.closed_events == 2
    finally:
        link.close()
        if rx is not None:
            rx.close()


def test_a_frame_from_a_closed_address_opens_it():
    """A GCS that talks listens: a peer's frame opens its address at once, without waiting for a heartbeat."""
    gcs = _listen((LOCALHOST, 0))
    link = UdpLink("gcs", (LOCALHOST, 0), [], 1, 1)
    try:
        tx = new_codec(255, 190)
        gcs.sendto(HEARTBEAT.pack(tx), link.local_addr)
        assert [m.get_type() for m, _a in link.receive()] == ["HEARTBEAT"]
        peer = gcs.getsockname()
        gcs.close()
        _stream(link, 0)
        _stream(link, 1)
        assert link.closed == {peer}
        gcs = _listen(peer)
        gcs.sendto(HEARTBEAT.pack(tx), link.local_addr)
        link.receive()
        assert link.closed == set()
        _stream(link, 2)
        assert [seq for _mid, seq in _received(gcs)] == [2]
    finally:
        link.close()
        gcs.close()


# A run of operations on a link with two remotes: (op, remote index); ops: 0 stream frame, 1 heartbeat,
# 2 other broadcast (STATUSTEXT), 3 start listening, 4 stop listening, 5 the loop's receive (woken by poll)
OPS = st.lists(st.tuples(st.integers(0, 5), st.integers(0, 1)), min_size=1, max_size=40)


@settings(max_examples=60, deadline=None)
@given(ops=OPS)
def test_whatever_binds_and_sends_come_a_listener_gets_all_it_should_exactly_once_in_order(ops):
    """The model: a remote that listens gets every heartbeat and broadcast, and every stream frame sent after
    the first heartbeat or broadcast it received (before that it may have been paused); never a frame twice,
    never out of order. After the loop's receive: the error queue is empty; a remote that stopped listening and
    was sent any frame since is closed, one that listens and was probed since is open."""
    remotes = [_closed_port(), _closed_port()]
    link = UdpLink("gcs", (LOCALHOST, 0), list(remotes), 1, 1)
    rx: list[socket.socket | None] = [None, None]
    heard: list[list[int]] = [[], []]  # seq numbers each remote received
    expected: list[list[int]] = [[], []]  # what it must have received (seq), in order
    probed = [False, False]  # since it listens, a non-stream frame reached it: streams flow from then on
    dead_sent = [False, False]  # not listening, and a frame was sent since it stopped
    seq = 0
    try:
        for op, i in ops:
            if op in (0, 1, 2):
                if op == 0:
                    _stream(link, seq)
                elif op == 1:
                    link.send(HEARTBEAT)
                else:
                    link.send(M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"x", 0, 0))
                for j in (0, 1):
                    if rx[j] is None:
                        dead_sent[j] = True
                        continue
                    if op != 0 or probed[j]:
                        expected[j].append(seq)
                    if op != 0:
                        probed[j] = True
                seq = (seq + 1) & 0xFF
            elif op == 3 and rx[i] is None:
                rx[i] = _listen(remotes[i])
                probed[i] = dead_sent[i] = False
            elif op == 4 and rx[i] is not None:
                heard[i] += [s for _m, s in _received(rx[i])]
                rx[i].close()
                rx[i] = None
            elif op == 5:
                link.receive()
                assert refused_destinations(link.sock) == [], "a refusal left unread: poll() would stay ready"
                for j in (0, 1):
                    if dead_sent[j]:
                        assert remotes[j] in link.closed, f"remote {j} stopped listening, still streamed to"
                    if rx[j] is not None and probed[j]:
                        assert remotes[j] not in link.closed, f"remote {j} listens, probed, still paused"
            for j in (0, 1):
                if rx[j] is not None:
                    heard[j] += [s for _m, s in _received(rx[j])]
        for j in (0, 1):
            got = set(heard[j])
            assert len(got) == len(heard[j]), f"remote {j}: a frame received twice: {heard[j]}"
            missing = [s for s in expected[j] if s not in got]
            assert not missing, f"remote {j}: frames {missing} never arrived (received {heard[j]})"
            order = [s for s in heard[j] if s in set(expected[j])]
            assert order == expected[j], f"remote {j}: out of order {heard[j]}"
        assert link.send_errors == 0
    finally:
        link.close()
        for s in rx:
            if s is not None:
                s.close()


def test_a_gcs_that_starts_listening_in_flight_gets_heartbeat_and_streams_within_a_simulated_second():
    """The vehicle (its real loop's step and flush, no simulator) with QGC's remote closed: in 2.4 s nothing but
    heartbeats goes there (measured 3 frames: the first, refused, and the 1 Hz heartbeats at t = 0 and 1 s; the
    1 Hz wall heartbeat may add one); a listener that binds then hears a HEARTBEAT within 1 s of simulated time
    (the stream's next one at t = 3 s, 150 steps on, or a wall one before) and from then on ATTITUDE at its
    default 15 Hz (NORMAL_RATES_HZ): 15 ± 1 in the next second (measured 15)."""
    import math
    import time

    from autopilot.hil_link import Odometry, SensorFrame
    from autopilot.runtime import Config, Vehicle

    sim = _listen((LOCALHOST, 0))
    qgc = _closed_port()
    v = Vehicle(Config(hil_addr=sim.getsockname(), gcs_bind=(LOCALHOST, 0), api_bind=(LOCALHOST, 0),
                       gcs_remotes=[qgc], api_remotes=[]))
    tx = new_codec(1, M.MAV_COMP_ID_IMU)
    period_us = v.period_usec
    k = 0
    rx = None

    def steps(n: int) -> None:
        nonlocal k
        for _ in range(n):
            odo = tx.odometry_encode(k * period_us, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, 0.0, 0.0, -0.05,
                                     [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21, [math.nan] * 21, 0,
                                     M.MAV_ESTIMATOR_TYPE_NAIVE, 100)
            v.control_step(SensorFrame(k * period_us, None, Odometry.of_message(odo)), time.monotonic())
            v.out.flush()
            v._receive_links([(ln, ln.sock.fileno()) for ln in v.links], {ln.sock.fileno() for ln in v.links}, 0.0)
            k += 1
            _received(sim)

    try:
        steps(600)
        gcs = v.links[0]
        assert gcs.closed == {qgc} and gcs.stream_destinations() == []
        sent_closed = gcs.tx_frames
        rx = _listen(qgc)
        heard_at = None
        attitudes = 0
        for _ in range(2 * 250):
            steps(1)
            for mid, _seq in _received(rx):
                if mid == M.MAVLINK_MSG_ID_HEARTBEAT and heard_at is None:
                    heard_at = k - 1  # the step that sent it
                elif mid == M.MAVLINK_MSG_ID_ATTITUDE and heard_at is not None and k <= heard_at + 250:
                    attitudes += 1
        assert heard_at is not None and heard_at - 600 <= 150, f"first heartbeat after {heard_at - 600} steps"
        assert 14 <= attitudes <= 16, attitudes
        assert gcs.closed == set()
        assert sent_closed <= 3 + 3, f"{sent_closed} frames to a closed port in 2.4 s: heartbeats and the first"
    finally:
        v.close()
        sim.close()
        if rx is not None:
            rx.close()


# Stream-clock steps of 4 ms (the control period), now and then a stall (a jump ahead) or time going back.
CLOCK_STEPS = st.lists(st.sampled_from([0.004] * 8 + [0.4, 3.0, -2.0]), min_size=1, max_size=600)


@settings(max_examples=60, deadline=None)
@given(steps=CLOCK_STEPS, switches=st.lists(st.integers(0, 599), max_size=6))
def test_the_heartbeat_alone_is_due_exactly_when_a_heartbeat_only_scheduler_says_so(steps, switches):
    """While a link's destinations are all closed only its HEARTBEAT is scheduled (StreamScheduler.heartbeat_due).
    Oracle: a second scheduler that holds HEARTBEAT alone, asked due() at the same times. Whenever the link
    listens again (full due() in between, at the ``switches``), the heartbeat keeps the oracle's times and no
    other stream comes twice in a step."""
    from autopilot.services import streams

    hb = M.MAVLINK_MSG_ID_HEARTBEAT
    s = streams.StreamScheduler(streams.ONBOARD_RATES_HZ, 0.004)
    oracle = streams.StreamScheduler({hb: streams.ONBOARD_RATES_HZ[hb]}, 0.004)
    listening = True
    t = 0.0
    for k, dt in enumerate(steps):
        t = max(0.0, t + dt)
        if k in switches:
            listening = not listening
        want = oracle.due(t) == [hb]
        if listening:
            got = s.due(t)
            assert len(got) == len(set(got))
            assert (hb in got) == want, (k, t)
        else:
            assert s.heartbeat_due(t) == want, (k, t)
