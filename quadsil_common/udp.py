"""UDP helpers both ends of a MAVLink link use: one datagram decoded on its own, and the poll-then-sleep wait.

- :func:`decode_datagram`: pymavlink's parser over exactly one datagram (a truncated frame never joins the next
  datagram), bad frames counted, never raises;
- :func:`wait_readable`: the sockets that are readable, polled for a short budget (:data:`SPIN_S`) before
  sleeping in ``select()``;
- :func:`report_refusals` / :func:`refused_destinations`: the kernel's word that a destination's port is closed
  (Linux ``IP_RECVERR``).
"""

from __future__ import annotations

import os
import select
import socket
import sys
import time

from quadsil_common.mav import mavlink

RECV_BYTES = 65535  # the largest UDP payload: a recvfrom never truncates a datagram
# While the peer answers within FAST_S (wall), a waiting loop polls for up to SPIN_S (yielding the CPU to anything
# runnable) instead of sleeping in the kernel. Measured on the 2-core VM: code that ran after a ~60 µs sleep is
# ~1.7x slower than the same code after a busy wait (a halted vCPU comes back cold), and a sleeping receiver costs
# the sender a wake-up; the simulator–autopilot pair ran 9–12x real time sleeping, 21–25x polling. The budget is
# longer than FAST_S because a fast peer is now and then preempted for a millisecond or two (a GCS script and a
# Zenoh router beside the pair on 2 cores): the recorded user flight ran 12.1x with a 500 µs budget, 13.8x with
# 2 ms (4 interleaved pairs). A paced, slow or absent peer costs no CPU: after SLOW_STREAK waits longer than FAST_S
# in a row (:class:`SpinGate`) the loop sleeps. QUADSIL_SPIN_US sets the budget (0: never poll), for machines
# shared with other work.
SPIN_S = float(os.environ.get("QUADSIL_SPIN_US", "2000")) * 1e-6
FAST_S = min(500e-6, SPIN_S)
SLOW_STREAK = 3
_now = time.perf_counter  # spin deadlines: wall time, whatever clock the caller injects elsewhere
_yield = getattr(os, "sched_yield", lambda: None)

# Linux reports ICMP "port unreachable" on an unconnected UDP socket only with IP_RECVERR (in.h: 11): an entry in
# the socket's error queue naming the destination, and the socket's next send or receive fails once with
# ECONNREFUSED (a send that fails so is not sent). On loopback the entry is there when the refused sendto returns.
_IP_RECVERR = getattr(socket, "IP_RECVERR", 11)
_MSG_ERRQUEUE = getattr(socket, "MSG_ERRQUEUE", 0)
ERRQUEUE_DRAIN = 64  # error-queue entries read at most per call: bounded, whatever arrived

__all__ = [
    "FAST_S", "RECV_BYTES", "SPIN_S", "SpinGate", "decode_datagram", "refused_destinations", "report_refusals",
    "reset_parser", "wait_readable",
]


def report_refusals(sock: socket.socket) -> bool:
    """Have the kernel report datagrams of ``sock`` (an unconnected UDP socket) refused by their destination
    (ICMP port unreachable: nobody listens there) in its error queue; False where the platform cannot."""
    if not (sys.platform.startswith("linux") and _MSG_ERRQUEUE):
        return False
    try:
        sock.setsockopt(socket.IPPROTO_IP, _IP_RECVERR, 1)
    except OSError:
        return False
    return True


def refused_destinations(sock: socket.socket) -> list | None:
    """Empty ``sock``'s error queue (a pending entry keeps the socket readable for poll and fails its next send):
    the destinations reported refused, oldest first; None if the queue cannot be read."""
    if not _MSG_ERRQUEUE:
        return None
    out = []
    for _ in range(ERRQUEUE_DRAIN):
        try:
            _data, _anc, _flags, addr = sock.recvmsg(512, 512, _MSG_ERRQUEUE)
        except (BlockingIOError, InterruptedError):
            break
        except OSError:
            return None
        out.append(addr)
    return out


class SpinGate:
    """Whether the next wait polls (:attr:`spin_s` = :data:`SPIN_S`) or sleeps (0): it polls after a wait
    shorter than :data:`FAST_S` until :data:`SLOW_STREAK` waits in a row were longer (one slow answer, the peer
    preempted, is no sign of a paced peer, whose every answer is slow)."""

    __slots__ = ("slow", "spin_s")

    def __init__(self) -> None:
        self.slow = SLOW_STREAK  # nothing heard yet: sleep
        self.spin_s = 0.0

    def waited(self, wait_s: float) -> None:
        """The wait that just ended took ``wait_s`` (wall)."""
        if wait_s < FAST_S:
            self.slow = 0
            self.spin_s = SPIN_S
        else:
            self.slow += 1
            if self.slow >= SLOW_STREAK:
                self.spin_s = 0.0


def reset_parser(parser: mavlink.MAVLink) -> None:
    """Forget any partial frame: each UDP datagram is parsed on its own."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mavlink.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


def decode_datagram(parser: mavlink.MAVLink, data: bytes) -> tuple[list, int]:
    """(valid MAVLink messages, count of bad frames) of one datagram; never raises.

    The parser is reset first, so that a frame truncated in an earlier datagram never joins this one; a frame
    truncated at the end of this datagram counts as bad.
    """
    reset_parser(parser)
    try:
        msgs = parser.parse_buffer(data) or []
    except Exception:  # noqa: BLE001 - pymavlink raises many kinds on hostile input; count, never crash
        reset_parser(parser)
        return [], 1
    good = [m for m in msgs if m.get_type() != "BAD_DATA"]  # by name: any dialect's parser (mavutil's is 'all')
    bad = len(msgs) - len(good) + (1 if parser.buf_len() else 0)  # + a truncated frame at the end
    return good, bad


def wait_readable(poller: select.poll, socks: list, spin_s: float, timeout_s: float) -> set[int]:
    """The file descriptors of ``socks`` that are readable: ``poller`` (``socks`` registered for POLLIN) polled
    for up to ``spin_s``, yielding the CPU to anything else runnable between two looks, else ``select()`` for
    up to ``timeout_s`` more. Empty if nothing became readable."""
    if spin_s > 0.0:
        # Polling readiness is lockless in the kernel: the peer's sendto does not contend with the look.
        poll = poller.poll
        until = _now() + spin_s
        while True:
            ready = poll(0)
            if ready:
                return {fd for fd, _ev in ready}
            if _now() >= until:
                break
            _yield()
    return {s.fileno() for s in select.select(socks, [], [], timeout_s)[0]}
