"""Holding simulated time for a test: the simulator's control port (`--control-port`, docs/testing.md#holds).

A test that sends commands from outside the vehicle cannot say at which simulated step they act: at --speed 0
the vehicle runs many steps per millisecond. A *hold* fixes that, as a paused Gazebo world does: the simulator
stops before the set of simulated time T (it re-sends the last, already answered set, so that neither side's
watchdog fires) until it is told to go on; whatever the GCS sent meanwhile the autopilot has taken in before
that set reaches it, so it acts at the control step of T, in every run.

The port speaks JSON, one object per UDP datagram, on 127.0.0.1 only:

- ``{"run_until_s": T}``: go on (if held) and hold again at the first set with ``t >= T``; ``null``: run on;
- ``{"status": true}``: just the answer.

Every request is answered to its sender with the state: ``{"t_s", "held", "hold_at_s"}`` and ``"error"`` for a
request refused (malformed JSON, unknown keys, a time that is not a finite number, a hold in the past). When a
hold is reached, every address that asked for it since the last hold gets ``{"held": true, "t_s": T, ...}``.
"""

from __future__ import annotations

import json
import math
import socket
import time

from quadsil_common.ports import LOCALHOST

USEC_PER_S = 1_000_000
MAX_REQUEST_BYTES = 512  # a request is a few dozen bytes; anything longer is refused unread
MAX_WAITERS = 8  # addresses told when the hold is reached (a test has one; a flood cannot grow the list)
MAX_HOLD_S = 1e7  # a hold beyond ~115 days of simulated time is a mistake, not a plan


def parse_request(data: bytes) -> tuple[dict | None, str | None]:
    """(request, None) for a well-formed request, else (None, why). A request is ``{"run_until_s": T | null}``
    or ``{"status": true}``; T a finite number of seconds in [0, MAX_HOLD_S]."""
    if len(data) > MAX_REQUEST_BYTES:
        return None, f"request of {len(data)} bytes (at most {MAX_REQUEST_BYTES})"
    try:
        req = json.loads(data.decode("utf-8"), parse_constant=lambda c: _reject_constant(c))
    except (UnicodeDecodeError, ValueError) as e:
        return None, f"not a JSON request: {e}"
    if not isinstance(req, dict):
        return None, "a request is a JSON object"
    unknown = set(req) - {"run_until_s", "status"}
    if unknown:
        return None, f"unknown keys {sorted(unknown)}: run_until_s, status"
    if "run_until_s" in req:
        t = req["run_until_s"]
        if t is not None and (isinstance(t, bool) or not isinstance(t, int | float)):
            return None, f"run_until_s must be a number of seconds or null, got {t!r}"
        if t is not None and not (math.isfinite(t) and 0 <= t <= MAX_HOLD_S):
            return None, f"run_until_s must be in [0, {MAX_HOLD_S:g}] s, got {t!r}"
    elif req.get("status") is not True:
        return None, 'nothing asked: {"run_until_s": T} or {"status": true}'
    return req, None


def _reject_constant(name: str):
    raise ValueError(f"{name} is not a number of seconds")


class HoldControl:
    """The control port and the hold it sets: :attr:`hold_at_usec` (None = run on), read by the loop."""

    def __init__(self, port: int, hold_at_s: float | None = None, period_usec: int = 4000):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCALHOST, port))
        self.sock.setblocking(False)
        self.period_usec = period_usec
        self.hold_at_usec: int | None = None if hold_at_s is None else self._usec(hold_at_s)
        self.held_at_usec: int | None = None  # the time the loop is held at, while it is
        self._waiters: list[tuple[str, int]] = []
        self.requests = 0
        self.refused = 0

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def _usec(self, t_s: float) -> int:
        """The first set time at or after ``t_s``: a whole number of control periods."""
        return math.ceil(round(t_s * USEC_PER_S) / self.period_usec) * self.period_usec

    def due(self, t_usec: int) -> bool:
        """Whether the loop must hold before the set of ``t_usec``."""
        return self.hold_at_usec is not None and t_usec >= self.hold_at_usec

    def poll(self, t_usec: int) -> None:
        """Take every request waiting on the port (never blocks) at simulated time ``t_usec``."""
        for _ in range(64):  # bounded: a flood is read over several polls, never all at once
            try:
                data, addr = self.sock.recvfrom(MAX_REQUEST_BYTES + 1)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from an answer to a client that left
                continue
            self.requests += 1
            req, why = parse_request(data)
            if req is not None and "run_until_s" in req:
                why = self._run_until(req["run_until_s"], t_usec, addr)
            if why is not None:
                self.refused += 1
            self._send(addr, t_usec, error=why)

    def _run_until(self, t_s: float | None, t_usec: int, addr) -> str | None:
        if t_s is None:
            self.hold_at_usec = None
            return None
        at = self._usec(t_s)
        if at < t_usec:
            return f"run_until_s {t_s:g} is in the past (t = {t_usec / USEC_PER_S:.3f} s)"
        self.hold_at_usec = at
        here = t_usec if self.held_at_usec is None else self.held_at_usec
        if at > here and addr not in self._waiters and len(self._waiters) < MAX_WAITERS:
            self._waiters.append(addr)  # told when the loop gets there (held at `here` already: the answer says so)
        return None

    def reached(self, t_usec: int) -> None:
        """The loop holds at ``t_usec`` now: tell whoever asked for it."""
        self.held_at_usec = t_usec
        waiters, self._waiters = self._waiters, []
        for addr in waiters:
            self._send(addr, t_usec)

    def released(self) -> None:
        self.held_at_usec = None

    def state(self, t_usec: int) -> dict:
        held = self.held_at_usec is not None
        return {
            "t_s": (self.held_at_usec if held else t_usec) / USEC_PER_S,
            "held": held,
            "hold_at_s": None if self.hold_at_usec is None else self.hold_at_usec / USEC_PER_S,
        }

    def _send(self, addr, t_usec: int, error: str | None = None) -> None:
        msg = self.state(t_usec)
        if error is not None:
            msg["error"] = error
        try:
            self.sock.sendto(json.dumps(msg).encode(), addr)
        except OSError:
            pass  # a client that went away: nothing to tell

    def close(self) -> None:
        self.sock.close()


class HoldClient:
    """The test's side of the control port: :meth:`run_until` runs the simulation on to a hold and returns there."""

    def __init__(self, port: int, host: str = LOCALHOST):
        self.addr = (host, port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCALHOST, 0))

    def request(self, req: dict, timeout_s: float = 5.0) -> dict:
        """Send ``req``; the simulator's answer to it (raises TimeoutError, or RuntimeError with its refusal)."""
        return self._exchange(req, lambda _m: True, timeout_s)

    def status(self, timeout_s: float = 5.0) -> dict:
        return self.request({"status": True}, timeout_s)

    def run_until(self, t_s: float | None, timeout_s: float = 60.0) -> dict:
        """Run on to the first set with ``t >= t_s`` and return once held there (``None``: run on, no hold);
        the state then, ``{"t_s", "held", "hold_at_s"}``."""
        if t_s is None:
            return self.request({"run_until_s": None}, timeout_s)
        target: list[float] = []

        def arrived(m: dict) -> bool:
            if not target:
                target.append(m["hold_at_s"])  # the first answer says where the hold is (whole periods)
            return m["held"] and m["t_s"] == target[0]

        return self._exchange({"run_until_s": t_s}, arrived, timeout_s)

    def _exchange(self, req: dict, done, timeout_s: float) -> dict:
        deadline = time.monotonic() + timeout_s
        data = json.dumps(req).encode()
        answered = False
        while True:
            if not answered:
                self.sock.sendto(data, self.addr)  # again after a second without an answer: idempotent
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"simulator control port {self.addr[1]}: no answer to {req} in {timeout_s:g} s")
            self.sock.settimeout(min(left, 1.0))
            try:
                raw, _ = self.sock.recvfrom(4096)
            except TimeoutError:
                continue
            msg = json.loads(raw)
            if "error" in msg:
                raise RuntimeError(f"simulator control port: {msg['error']}")
            answered = True
            if done(msg):
                return msg

    def close(self) -> None:
        self.sock.close()
