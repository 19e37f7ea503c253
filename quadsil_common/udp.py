"""UDP helpers both ends of a MAVLink link use: one datagram decoded on its own, and the poll-then-sleep wait.

- :func:`decode_datagram`: pymavlink's parser over exactly one datagram (a truncated frame never joins the next
  datagram), bad frames counted, never raises;
- :func:`wait_readable`: the sockets that are readable, polled for a short budget (:data:`SPIN_S`) before
  sleeping in ``select()``.
"""

from __future__ import annotations

import os
import select
import time

from quadsil_common.mav import mavlink

RECV_BYTES = 65535  # the largest UDP payload: a recvfrom never truncates a datagram
# While the peer answers within this (wall) time, a waiting loop polls (yielding the CPU to anything runnable)
# instead of sleeping in the kernel. Measured on the 2-core VM: code that ran after a ~60 µs sleep is ~1.7x
# slower than the same code after a busy wait (a halted vCPU comes back cold), and a sleeping receiver costs
# the sender a wake-up; the simulator–autopilot pair ran 9–12x real time sleeping, 21–25x polling. Callers
# poll only while the answers come that fast (unpaced lockstep): a paced, slow or absent peer costs no CPU.
# QUADSIL_SPIN_US sets the budget (0: never poll), for machines shared with other work.
SPIN_S = float(os.environ.get("QUADSIL_SPIN_US", "500")) * 1e-6
_now = time.perf_counter  # spin deadlines: wall time, whatever clock the caller injects elsewhere
_yield = getattr(os, "sched_yield", lambda: None)

__all__ = ["RECV_BYTES", "SPIN_S", "decode_datagram", "reset_parser", "wait_readable"]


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
