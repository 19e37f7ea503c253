"""Parameter protocol on :class:`autopilot.params.ParamStore` (docs/mavlink.md#parameter-protocol).

- ``PARAM_REQUEST_LIST`` (to comp 1 or 0): every parameter as PARAM_VALUE with its stable index and the
  constant count, to the requester, paced at :data:`LIST_BATCH` per :data:`LIST_PERIOD_S`; a new request
  restarts that requester's list.
- ``PARAM_REQUEST_READ``: ``param_index`` ≥ 0 by index (name ignored), −1 by name. Unknown ⇒ ``PARAM_ERROR``
  (DOES_NOT_EXIST) + STATUSTEXT. QGC's PX4 ``_HASH_CHECK`` probe is ignored quietly (QGC then lists
  everything).
- ``PARAM_SET``: the value is decoded with the *sent* ``param_type`` (INT32 byte-wise, REAL32); the answer is
  always a **broadcast** PARAM_VALUE with the resulting value, index and count — the unchanged value when
  refused (out of range, wrong type, read-only, refused in flight), and then, first, ``PARAM_ERROR`` to the
  sender and a STATUSTEXT with the reason (docs/mavlink.md, "Parameter protocol": why first). Unknown name ⇒
  PARAM_ERROR + STATUSTEXT (no PARAM_VALUE: there is no index to send).
- Every internal change (e.g. CTRL_PRESET reloading gains) is broadcast as PARAM_VALUE too.
"""

from __future__ import annotations

import os
from collections.abc import Callable

from autopilot import params as P
from autopilot.commander import ACCEPTED, SEV_INFO, Decision, denied
from quadsil_common.mav import mavlink

M = mavlink
LIST_BATCH = 20  # PARAM_VALUE per batch per list request
LIST_PERIOD_S = 0.005  # at most one batch per 5 ms (wall clock): ≤ 4000 PARAM_VALUE/s per requester
HASH_CHECK = "_HASH_CHECK"


class ParamService:
    """``send(msg, link, addr)`` answers a peer, ``broadcast(msg)`` reaches all links, ``say(sev, text)``."""

    def __init__(
        self,
        store: P.ParamStore,
        sysid: int,
        compid: int,
        send: Callable,
        broadcast: Callable,
        say: Callable[[int, str], None],
    ):
        self.store = store
        self.sysid, self.compid = sysid, compid
        self._send, self._broadcast, self._say = send, broadcast, say
        self._lists: dict[tuple, list] = {}  # (link name, addr) -> [link, addr, next index]
        self._changed: dict[str, None] = {}
        self._last_batch_s = -1e9
        store.listeners.append(lambda name, value: self._changed.setdefault(name, None))

    def value_message(self, name: str):
        d = self.store.table.decl(name)
        return M.MAVLink_param_value_message(
            param_id=name.encode("ascii"),
            param_value=P.encode_value(d.ptype, self.store[name]),
            param_type=d.ptype,
            param_count=len(self.store.table),
            param_index=self.store.table.index[name],
        )

    def _error(self, msg, link, addr, name: str, index: int, code: int, reason: str) -> None:
        self._send(
            M.MAVLink_param_error_message(
                target_system=msg.get_srcSystem(),
                target_component=msg.get_srcComponent(),
                param_id=name.encode("ascii", "replace")[:16],
                param_index=index,
                error=code,
            ),
            link,
            addr,
        )
        self._say(M.MAV_SEVERITY_WARNING, f"Param: {reason}")

    def _for_me(self, msg) -> bool:
        return msg.target_system in (self.sysid, 0) and msg.target_component in (
            self.compid,
            M.MAV_COMP_ID_ALL,
        )

    def handle(self, msg, link, addr) -> bool:
        """Process one message if it belongs to the parameter protocol; True if it did."""
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_me(msg):
                self._lists[(link.name, addr)] = [link, addr, 0]
            return True
        if mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            if self._for_me(msg):
                self._read(msg, link, addr)
            return True
        if mid == M.MAVLINK_MSG_ID_PARAM_SET:
            if self._for_me(msg):
                self._set(msg, link, addr)
            return True
        return False

    def _read(self, msg, link, addr) -> None:
        table = self.store.table
        if msg.param_index >= 0:
            if msg.param_index >= len(table):
                self._error(
                    msg,
                    link,
                    addr,
                    "",
                    msg.param_index,
                    M.MAV_PARAM_ERROR_DOES_NOT_EXIST,
                    f"no parameter index {msg.param_index}",
                )
                return
            name = table.decls[msg.param_index].name
        else:
            name = P.param_id_str(msg.param_id)
            if name == HASH_CHECK:
                return  # QGC's PX4 cache probe: no hash here, QGC falls back to the full list
            if name not in table:
                self._error(msg, link, addr, name, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"unknown {name}")
                return
        self._send(self.value_message(name), link, addr)

    def _set(self, msg, link, addr) -> None:
        name = P.param_id_str(msg.param_id)
        if name not in self.store.table:
            self._error(msg, link, addr, name, -1, M.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"unknown {name}")
            return
        ptype = int(msg.param_type)
        if ptype in (P.INT32, P.REAL32):
            value = P.decode_value(ptype, msg.param_value)
        else:
            value = float(msg.param_value)
        res = self.store.set(name, value, ptype)
        if not res.ok:
            # Why, before the echo: MAVSDK re-sends a PARAM_SET whose echo differs from what it set (it takes it for
            # a stale answer), and the re-sent set's PARAM_ERROR could then fail the user's next get of that name
            # (a CI run: get_param_float after a refused set gave VALUE_OUT_OF_RANGE). PARAM_ERROR first ends
            # MAVSDK's set at once; QGC and MAVProxy read only the echo.
            self._error(msg, link, addr, name, self.store.table.index[name], res.error, res.reason)
        self._changed.setdefault(name, None)  # the echo goes out even when nothing changed
        self.flush()

    def flush(self) -> None:
        """Broadcast PARAM_VALUE for every parameter that changed (or was set) since the last flush."""
        while self._changed:
            name = next(iter(self._changed))
            del self._changed[name]
            self._broadcast(self.value_message(name))

    def tick(self, wall_s: float) -> None:
        """Paced list transfers and pending change broadcasts."""
        self.flush()
        if wall_s - self._last_batch_s < LIST_PERIOD_S:
            return
        self._last_batch_s = wall_s
        n = len(self.store.table)
        for key in list(self._lists):
            link, addr, i = self._lists[key]
            end = min(i + LIST_BATCH, n)
            for k in range(i, end):
                self._send(self.value_message(self.store.table.decls[k].name), link, addr)
            if end >= n:
                del self._lists[key]
            else:
                self._lists[key][2] = end


class ParamStorage:
    """The parameter file (``--params FILE``): loaded at start, MAV_CMD_PREFLIGHT_STORAGE read/write/reset,
    and saved at exit with ``--save-params-on-exit``. ``armed()`` guards load and reset (refused in flight);
    ``say`` announces (STATUSTEXT), ``log`` writes a line on stderr."""

    def __init__(self, store: P.ParamStore, path: str | None, armed: Callable[[], bool], say, log) -> None:
        self.store, self.path = store, path
        self._armed, self._say, self._log = armed, say, log

    def load_at_start(self) -> None:
        path = self.path
        if path and os.path.exists(path):
            problems = self.store.load(path)
            for p in problems:
                self._log(f"parameter file: {p}")
            self._log(f"loaded parameters from {path}" + (f" ({len(problems)} bad lines skipped)" if problems else ""))
        elif path:
            self._log(f"parameter file {path} does not exist yet: defaults (it is written on PREFLIGHT_STORAGE)")

    def save(self) -> Decision:
        if not self.path:
            return denied("no parameter file: start with --params FILE")
        try:
            self.store.save(self.path)
        except OSError as e:
            return denied(f"cannot write {self.path}: {e.strerror}")
        self._say(SEV_INFO, f"Parameters saved to {os.path.basename(self.path)}")
        return ACCEPTED

    def load(self) -> Decision:
        if self._armed():
            return denied("disarm first")
        if not self.path or not os.path.exists(self.path):
            return denied("no parameter file to load")
        problems = self.store.load(self.path)
        for p in problems:
            self._log(f"parameter file: {p}")
        self._say(SEV_INFO, f"Parameters loaded ({len(problems)} bad lines)")
        return ACCEPTED

    def reset(self) -> Decision:
        if self._armed():
            return denied("disarm first")
        for d in self.store.table.decls:
            if not d.read_only:
                self.store.set(d.name, d.default, force=True)
        self._say(SEV_INFO, "Parameters reset to defaults")
        return ACCEPTED

    def save_at_exit(self) -> None:
        if not self.path:
            return
        try:
            self.store.save(self.path)
            self._log(f"parameters saved to {self.path}")
        except OSError as e:
            self._log(f"cannot save parameters to {self.path}: {e}")
