"""Outbox: every MAVLink message the vehicle sends to its GCS links leaves here, in the order it was made.

Telemetry built in a control step waits in the queue until the loop has answered the simulator; while anything
waits, replies and events queue behind it — else a GCS would see, e.g., a MISSION_ITEM_REACHED before the
position stream of the step that reached the item. ``flush`` sends the queue oldest first and stops early when
the simulator's next set is already there (the control step goes first) unless the queue is full.

The fault boundary of everything outbound: a message that cannot be packed (a field its type cannot carry) is
dropped and counted, and reported once per message type (a line on stderr and a STATUSTEXT); it never ends the
loop.
"""

from __future__ import annotations

import struct
import sys
import time
import traceback
from collections import deque

from quadsil_common.mav import mavlink as M

STATUSTEXT_LEN = 50
REFUSAL_REPEAT_S = 1.0  # a refusal's STATUSTEXT again no sooner than this (wall), per text
REFUSALS_PER_S = 5  # and at most this many refusal texts a wall second in all: a flood gets ACKs, not a storm
OUTBOX_MAX = 256  # telemetry messages queued behind control steps before they go out regardless


def log(text: str) -> None:
    """A line on the autopilot's stderr."""
    print(f"autopilot: {text}", file=sys.stderr, flush=True)


class Outbox:
    """Ordered sending on ``links``: ``send`` to one peer, ``broadcast`` to all, ``say`` a STATUSTEXT."""

    def __init__(self, links: list, clock=time.monotonic) -> None:
        self.links = links
        self.clock = clock
        self._refusals: dict[str, float] = {}  # text -> wall time it was last said
        self._budget = (0.0, 0)  # (second it counts, refusals said in it)
        self.refusals_suppressed = 0
        # (link, message or (class, wire values), addr, None = all or links.STREAM = all that listen): not sent yet
        self.queue: deque = deque()
        self._stxt_id = 0
        self.pack_failures: dict[str, int] = {}  # message name -> messages dropped: a value out of its field's range
        self.pack_bugs: dict[str, int] = {}  # message name -> messages dropped: a field of the wrong type (a bug)

    def _deliver(self, link, msg, addr) -> None:
        """Pack and send one message; a packing error is counted and reported, never raised."""
        try:
            if type(msg) is tuple:
                link.send_wire(*msg, addr)
            else:
                link.send(msg, addr)
        except (ValueError, OverflowError, struct.error) as e:  # a value the field cannot carry
            self._failed(msg, self.pack_failures, str(e), "value out of range")
        except TypeError:  # a field of the wrong kind (None, a string): a builder's bug, not the vehicle's state
            self._failed(msg, self.pack_bugs, traceback.format_exc(), "internal error")

    def _failed(self, msg, counts: dict, why: str, short: str) -> None:
        """Count a message that did not pack; the first of each type is reported on stderr and as STATUSTEXT."""
        name = msg[0].msgname if type(msg) is tuple else msg.get_type()
        n = counts.get(name, 0)
        counts[name] = n + 1
        if n == 0:
            log(f"cannot pack {name} ({short}): {why}; dropped (reported once, counted in stats)")
            self.say(M.MAV_SEVERITY_ERROR, f"{name} not sent: {short}"[:50])

    def send(self, msg, link, addr) -> None:
        if self.queue:
            self.queue.append((link, msg, addr))
        else:
            self._deliver(link, msg, addr)

    def broadcast(self, msg) -> None:
        for link in self.links:
            self.send(msg, link, None)

    def send_to_peer(self, msg, peer) -> None:
        """``peer`` = (link, addr), as the mission server names its peers."""
        link, addr = peer
        self.send(msg, link, addr)

    def say(self, severity: int, text: str, refusal: bool = False) -> None:
        """STATUSTEXT on every link (chunked above 50 characters, MAVLink's id/chunk_seq) and on stderr.

        A ``refusal`` (a denied command, a refused setpoint) is rate-limited: the same text at most once per
        REFUSAL_REPEAT_S, and REFUSALS_PER_S in all; the rest are counted (``refusals_suppressed``)."""
        if refusal and not self._may_refuse(text):
            self.refusals_suppressed += 1
            return
        log(f"[{M.enums['MAV_SEVERITY'][severity].name[13:]}] {text}")
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.broadcast(M.MAVLink_statustext_message(severity=severity, text=data, id=0, chunk_seq=0))
            return
        self._stxt_id = self._stxt_id % 65535 + 1
        chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        for k, chunk in enumerate(chunks):
            self.broadcast(
                M.MAVLink_statustext_message(severity=severity, text=chunk, id=self._stxt_id, chunk_seq=k)
            )

    def _may_refuse(self, text: str) -> bool:
        now = self.clock()
        last = self._refusals.get(text)
        if last is not None and now - last < REFUSAL_REPEAT_S:
            return False
        second, n = self._budget
        if int(now) != second:
            second, n = int(now), 0
        if n >= REFUSALS_PER_S:
            return False
        self._budget = (second, n + 1)
        if len(self._refusals) > 256:  # bounded: forget texts not said for a while
            self._refusals = {k: t for k, t in self._refusals.items() if now - t < REFUSAL_REPEAT_S}
        self._refusals[text] = now
        return True

    def queue_telemetry(self, link, msg) -> None:
        self.queue.append((link, msg, None))

    def flush(self, hil_waiting=None) -> None:
        """Send the queue, oldest first; stop early when ``hil_waiting()`` says a HIL datagram is there (at 40x
        real time a step's telemetry may take longer to send than the simulator takes to integrate a period);
        the rest goes out after that step."""
        out = self.queue
        while out:
            if hil_waiting is not None and len(out) < OUTBOX_MAX and hil_waiting():
                return
            link, msg, addr = out.popleft()
            self._deliver(link, msg, addr)
