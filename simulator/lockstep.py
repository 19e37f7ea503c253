"""The HIL link's state (waiting, free-run, lockstep) and the wait for the autopilot's answer to each set.

In lockstep the simulator, having sent the set of time ``t``, waits for ``HIL_ACTUATOR_CONTROLS`` with the same
``time_usec`` (``flags`` bit 0 = lockstep), applies ``controls[0..3]`` (motors 1..4, fraction of ``v_max``; all 0
unless ``mode`` has the armed bit), integrates one control period and sends the next set (PX4-style).

States of the link:

- *waiting* (default, ``wait_for_autopilot``): the world is paused at t = 0 until the first valid MAVLink
  datagram arrives; its sender becomes the peer. Starting paused keeps an airborne start from falling while
  the autopilot boots.
- *free-run* (PX4-like, the default after waiting): sets are sent to the peer (once known) and the plant
  advances with motors off, paced at ``speed`` (real time when speed is 0, so that the autopilot can join),
  until the first actuator message with the lockstep flag. An autopilot that answers without the flag is
  flown without lockstep: its latest controls are applied.
- *hold-start* (``hold_start``, ``--hold-start``): instead of free-running, time stays at t = 0 and the first
  set is re-sent every ``resend_timeout_s`` until the autopilot answers it, so that the flight starts in
  lockstep at exactly t = 0 whatever the load — what a SIL flight that must equal the in-process closed loop
  (same seed, same flight) needs. It implies waiting for the autopilot.
- *lockstep*: exactly one control period per answered set. No answer within ``resend_timeout_s`` (wall): the
  same set (same bytes, same ``time_usec``) is sent again and counted. Answers whose ``time_usec`` is not the
  pending one are stale: ignored and counted (an autopilot answering a resent set twice produces one). No
  answer at all for ``lost_timeout_s`` — or for :data:`~simulator.hil_socket.PORT_CLOSED_LOST_S` once the
  kernel reports the autopilot's port closed (the process is gone, not just slow) — "autopilot lost": the
  caller exits or goes back to free-run (``on_lost``).

While the autopilot answers fast (within :data:`quadsil_common.udp.FAST_S`, once in the last three answers:
:class:`quadsil_common.udp.SpinGate`), the wait for its next answer polls instead of sleeping in the kernel
(:func:`quadsil_common.udp.wait_readable`).
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from quadsil_common.mav import mavlink
from quadsil_common.udp import SpinGate
from simulator.hil_socket import PORT_CLOSED_LOST_S, HilSocket, motor_cmd_from
from simulator.hil_stats import USEC_PER_S, HilStats
from simulator.pacing import DriftMeter, Pacer

if TYPE_CHECKING:
    from simulator.hil import HilConfig

LOCKSTEP_MARKER = "lockstep established"  # printed once; the launcher waits for this text
_LOCKSTEP = mavlink.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP


class Mode(enum.Enum):
    WAITING = "waiting for the autopilot"
    FREE_RUN = "free-running"
    LOCKSTEP = "lockstep"


class Lockstep:
    """The link's :attr:`mode` and the motor command of each control step (:meth:`await_answer` in lockstep,
    :meth:`poll_free_run` otherwise); :attr:`step` counts the control periods (the pacer's step index) and
    :attr:`stop_reason` ends every wait (set it to stop)."""

    def __init__(
        self,
        link: HilSocket,
        config: HilConfig,
        stats: HilStats,
        pacer: Pacer,
        drift: DriftMeter,
        log: Callable[[str], None],
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.link = link
        self.cfg = config
        self.stats = stats
        self.pacer = pacer
        self.drift = drift
        self.log = log
        self.clock = clock
        waiting = config.wait_for_autopilot or config.hold_start
        self.mode = Mode.WAITING if waiting else Mode.FREE_RUN
        self.step = 0
        self.stop_reason: str | None = None
        self.free_run_speed = config.speed if config.speed > 0 else 1.0
        self.free_cmd = np.zeros(4)  # in free-run: zero, or a non-lockstep autopilot's latest controls
        self._zero_cmd = np.zeros(4)
        self._warned_no_lockstep = False
        self._established = False  # lockstep established at least once (the marker line was printed)
        self._spin = SpinGate()  # poll or sleep while waiting for an answer (quadsil_common.udp)

    def enter(self, mode: Mode) -> None:
        """Switch to ``mode``: pace at its speed from the current step, its own jitter and drift figures."""
        self.mode = mode
        self.pacer.set_speed(self.cfg.speed if mode is Mode.LOCKSTEP else self.free_run_speed, self.step)
        self.pacer.reset_jitter()  # the statistics describe the current mode (lockstep, normally)
        self.drift.reset()
        self.link.warn_port_closed = self.link.in_lockstep = mode is Mode.LOCKSTEP

    def back_to_free_run(self) -> np.ndarray:
        """After the autopilot was lost: free-run with motors off; the command for this step."""
        self.log("back to free-run with motors off until the autopilot answers again")
        self.free_cmd = self._zero_cmd
        self.enter(Mode.FREE_RUN)
        return self.free_cmd

    def wait_for_peer(self) -> bool:
        """The world paused until the first valid MAVLink datagram; False if a stop came first."""
        self.log(f"waiting for the autopilot on udp {self.link.host}:{self.link.port} (world paused at t=0)")
        while self.stop_reason is None:
            self.link.recv(0.1)
            if self.link.peer is not None:
                return True
        return False

    def _lockstep_established(self, t_usec: int) -> None:
        self._established = True
        self.stats.lockstep_since_usec = t_usec
        peer = self.link.peer
        self.log(f"{LOCKSTEP_MARKER} with {peer[0]}:{peer[1]} at t={t_usec / USEC_PER_S:.3f} s")

    def _non_lockstep(self, msg) -> np.ndarray:
        if not self._warned_no_lockstep:
            self._warned_no_lockstep = True
            self.log("autopilot answers without the lockstep flag: flying without lockstep")
        self.free_cmd = motor_cmd_from(msg)
        if self.mode is not Mode.FREE_RUN:
            self.enter(Mode.FREE_RUN)
        return self.free_cmd

    def await_answer(self, t_usec: int) -> np.ndarray | None:
        """Lockstep: the motor command answering the set of ``t_usec``; None if the autopilot is lost or a
        stop was requested. Resends the set after each ``resend_timeout_s`` without an answer."""
        cfg, clock, st, link = self.cfg, self.clock, self.stats, self.link
        t_first = t_sent = clock()
        lost_at = t_first + cfg.lost_timeout_s
        resend_cost_s = 0.0  # resends count as send time, not wait time
        decode_before_s = st.decode_s  # decoding counts as decode time, not wait time
        spin_s = self._spin.spin_s
        try:
            while self.stop_reason is None:
                now = clock()
                if now >= lost_at:
                    st.lost += 1
                    self.log(
                        f"autopilot lost: no HIL_ACTUATOR_CONTROLS for {cfg.lost_timeout_s:.1f} s "
                        f"(waiting for the answer to t={t_usec / USEC_PER_S:.3f} s, "
                        f"{st.resends} resends so far)"
                    )
                    return None
                refused = link.refused_since
                if refused is not None and now - refused >= PORT_CLOSED_LOST_S and refused >= t_first:
                    st.lost += 1
                    self.log(
                        f"autopilot lost: its port is closed (no HIL_ACTUATOR_CONTROLS for "
                        f"{now - t_first:.2f} s, refused for {now - refused:.2f} s, "
                        f"waiting for the answer to t={t_usec / USEC_PER_S:.3f} s)"
                    )
                    return None
                resend_at = t_sent + cfg.resend_timeout_s
                if now >= resend_at:
                    link.resend_set()
                    st.resends += 1
                    t_sent = clock()
                    resend_cost_s += t_sent - now
                    continue
                answers = link.recv(min(resend_at, lost_at) - now, spin_s)
                spin_s = 0.0  # poll once per answer, then sleep on the socket
                for m in answers:
                    if not m.flags & _LOCKSTEP:
                        return self._non_lockstep(m)
                    if m.time_usec == t_usec:
                        if not self._established:  # --hold-start: the first answer, at t = 0
                            self.enter(Mode.LOCKSTEP)  # pace from now, not from when the hold began
                            self._lockstep_established(t_usec)
                        else:
                            self._spin.waited(clock() - t_first)  # a fast autopilot: poll for its next answer
                        return motor_cmd_from(m)
                    st.stale += 1
            return None
        finally:
            st.wait_s += clock() - t_first - resend_cost_s - (st.decode_s - decode_before_s)

    def poll_free_run(self, t_usec: int) -> np.ndarray | None:
        """Free-run: read datagrams until shortly before the next deadline; the first lockstep answer switches
        to lockstep (for this very set if it answers it, else by waiting for the answer to this set)."""
        clock, st, link = self.clock, self.stats, self.link
        c0 = clock()
        decode_before_s = st.decode_s
        deadline = self.pacer.deadline_s(self.step + 1) - 1.5e-3  # socket timeouts round up to whole ms
        cmd = None
        await_this_set = False
        while self.stop_reason is None and cmd is None and not await_this_set:
            for m in link.recv(deadline - clock()):
                if not m.flags & _LOCKSTEP:
                    self._non_lockstep(m)
                    continue
                self.enter(Mode.LOCKSTEP)
                self._lockstep_established(t_usec)
                if m.time_usec == t_usec:
                    cmd = motor_cmd_from(m)
                else:
                    st.stale += 1  # the answer to an earlier set: wait for the one to this set
                    await_this_set = True
                break
            if clock() >= deadline:
                break
        st.wait_s += clock() - c0 - (st.decode_s - decode_before_s)
        if await_this_set:
            return self.await_answer(t_usec)
        if cmd is None:
            cmd = self.free_cmd
        return cmd
