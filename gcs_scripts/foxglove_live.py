"""`quadsil telemetry --foxglove [PORT]`: the Zenoh telemetry live in Foxglove, over its WebSocket protocol.

`FoxgloveBridge` serves, on `ws://127.0.0.1:PORT` only (`foxglove-sdk`, subprotocol `foxglove.sdk.v1`):

- the same channels as an MCAP recording (`gcs_scripts.recording`): one per Zenoh key `quadsil/<sysid>/<topic>`,
  message encoding `json`, its topic's JSON Schema (`quadsil_common.schemas`); liveliness on
  `quadsil/<sysid>/alive/<process>`;
  (its latest state repeated every second, so that a client that connects later sees it too);
- a 3D scene: `/tf` (`foxglove.FrameTransforms`: `world` (z up, ENU) -> `ned` -> `quadsil_<sysid>/base_link`,
  the vehicle's true pose from `state`) and `/scene` (`foxglove.SceneUpdate`: the vehicle body, the reference
  path from `control.p_ref_ned_m` and the flown path from `state.p_ned_m`, each in frame `ned`).

Samples go from the Zenoh callbacks to a bounded queue and are logged on the bridge's own thread. In Foxglove:
Open connection -> Foxglove WebSocket -> `ws://127.0.0.1:8765`; a 3D panel with display frame `world`.
"""

from __future__ import annotations

import json
import math
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field

import foxglove
import zenoh
from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel
from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    FrameTransforms,
    LinePrimitive,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from quadsil_common import schemas

HOST = "127.0.0.1"  # never another address (docs/security.md: everything binds loopback)
DEFAULT_PORT = 8765  # Foxglove's default WebSocket port
ALL_KEYS = "quadsil/**"
ALIVE_KEYS = "quadsil/*/alive/*"
# NED -> ENU ("world", z up, what Foxglove's 3D panel shows): 180 deg about (1, 1, 0)/sqrt(2), so that
# north -> +y, east -> +x, down -> -z.
_NED_IN_WORLD = Quaternion(x=math.sqrt(0.5), y=math.sqrt(0.5), z=0.0, w=0.0)
_BODY_SIZE = Vector3(x=0.35, y=0.35, z=0.08)  # m, the drawn body (Table 2's arm span)
ALIVE_REPEAT_S = 1.0  # each process's liveliness state is logged again this often (a late client sees it)
_PATH_STEP_M = 0.05  # a path point only when the vehicle (or reference) moved this far: bounded and smooth


@dataclass
class _VehicleScene:
    flown: deque = field(default_factory=deque)
    ref: deque = field(default_factory=deque)
    pose: tuple[list[float], list[float]] | None = None  # (p_ned_m, q_wxyz)
    dirty: bool = False
    alive: dict[str, str] = field(default_factory=dict)  # liveliness key -> "put" | "delete", the latest


def _moved(path: deque, p: list[float], max_points: int) -> bool:
    if path and sum((a - b) ** 2 for a, b in zip(path[-1], p, strict=True)) < _PATH_STEP_M**2:
        return False
    path.append(p)
    while len(path) > max_points:
        path.popleft()
    return True


def _vec3(v) -> list[float] | None:
    if isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v):
        return [float(x) for x in v]
    return None


class FoxgloveBridge:
    """Zenoh `quadsil/**` -> a Foxglove WebSocket server on 127.0.0.1:`port` (0: a free port, see `.port`).

    `start()` opens the server and subscribes; `stop()` undeclares and stops the server. `counts` per channel
    topic, `problems`: `dropped` (queue full), `not_json` (a payload that is no JSON object: not forwarded),
    `refused` (more than `max_channels` keys), `errors` (a sample that could not be forwarded).
    """

    def __init__(self, session: zenoh.Session, port: int = DEFAULT_PORT, *, key_expr: str = ALL_KEYS,
                 scene_hz: float = 2.0, max_path_points: int = 5000, max_queue: int = 20_000,
                 max_channels: int = 256):
        if not 0 <= int(port) <= 65535:
            raise ValueError(f"port {port} is not a TCP port")
        self._session, self._port, self.key_expr = session, int(port), key_expr
        self.scene_period_s = 1.0 / scene_hz
        self.max_path_points, self.max_channels = max_path_points, max_channels
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._ctx = foxglove.Context()
        self._server = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._vehicles: dict[str, _VehicleScene] = {}
        self.counts: dict[str, int] = {}
        self.problems = {"dropped": 0, "not_json": 0, "refused": 0, "errors": 0}
        self._subs: list = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def port(self) -> int:
        return self._server.port if self._server is not None else self._port

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def start(self) -> FoxgloveBridge:
        self._server = foxglove.start_server(name="quadsil", host=HOST, port=self._port, context=self._ctx)
        self._tf = FrameTransformsChannel("/tf", context=self._ctx)
        self._scene = SceneUpdateChannel("/scene", context=self._ctx)
        self._thread = threading.Thread(target=self._loop, name="foxglove-bridge", daemon=True)
        self._thread.start()
        q = self._queue
        self._subs = [
            self._session.declare_subscriber(self.key_expr, lambda s: self._offer(q, False, s)),
            self._session.liveliness().declare_subscriber(ALIVE_KEYS, lambda s: self._offer(q, True, s),
                                                          history=True),
        ]
        return self

    def _offer(self, q: queue.Queue, alive: bool, s: zenoh.Sample) -> None:  # Zenoh thread: copy and go
        kind = "put" if s.kind == zenoh.SampleKind.PUT else "delete"
        try:
            q.put_nowait((alive, time.time(), str(s.key_expr), kind, s.payload.to_bytes()))
        except queue.Full:
            self.problems["dropped"] += 1

    def stop(self) -> None:
        for s in self._subs:
            s.undeclare()
        self._subs.clear()
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None

    def __enter__(self) -> FoxgloveBridge:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- the bridge's thread ---------------------------------------------------------------------------------

    def _loop(self) -> None:
        next_scene = next_alive = time.monotonic()
        while not self._stop.is_set():
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                item = None
            if item is not None:
                try:
                    self._forward(*item)
                except Exception:  # noqa: BLE001 - one bad sample never stops the bridge
                    self.problems["errors"] += 1
            now = time.monotonic()
            if now >= next_scene:
                next_scene = max(next_scene + self.scene_period_s, now)
                self._publish_scene()
            if now >= next_alive:  # a token is a state: say it again for clients that connected since
                next_alive = now + ALIVE_REPEAT_S
                for v in list(self._vehicles.values()):
                    for key, kind in v.alive.items():
                        self._log_alive(key, kind, time.time_ns())

    def _channel(self, key: str, topic: str) -> foxglove.Channel | None:
        ch = self._channels.get(key)
        if ch is None:
            if len(self._channels) >= self.max_channels:
                self.problems["refused"] += 1
                return None
            ch = self._channels[key] = foxglove.Channel(key, schema=schemas.schema(topic), context=self._ctx)
        return ch

    def _forward(self, alive: bool, rx_s: float, key: str, kind: str, payload: bytes) -> None:
        parts = key.split("/", 2)
        if len(parts) < 3 or parts[0] != "quadsil":
            return
        sysid, topic = parts[1], parts[2]
        ns = round(rx_s * 1e9)
        if alive:
            self._vehicles.setdefault(sysid, _VehicleScene()).alive[key] = kind
            self._log_alive(key, kind, ns)
            return
        if kind != "put":
            return
        try:
            rec = json.loads(payload)
        except ValueError:
            rec = None
        if not isinstance(rec, dict):
            self.problems["not_json"] += 1
            return
        ch = self._channel(key, topic)
        if ch is None:
            return
        ch.log(payload, log_time=ns)  # verbatim, as recorded
        self.counts[key] = self.counts.get(key, 0) + 1
        if topic == "state":
            self._on_state(sysid, rec, rx_s)
        elif topic == "control":
            v = self._vehicles.setdefault(sysid, _VehicleScene())
            p = _vec3(rec.get("p_ref_ned_m"))
            if p is not None and _moved(v.ref, p, self.max_path_points):
                v.dirty = True

    def _log_alive(self, key: str, kind: str, ns: int) -> None:
        ch = self._channel(key, schemas.ALIVE)
        if ch is not None:
            ch.log(json.dumps({"kind": kind}).encode(), log_time=ns)
            self.counts[key] = self.counts.get(key, 0) + 1

    def _on_state(self, sysid: str, rec: dict, rx_s: float) -> None:
        v = self._vehicles.setdefault(sysid, _VehicleScene())
        p, q = _vec3(rec.get("p_ned_m")), rec.get("q_wxyz")
        if p is None or not (isinstance(q, list) and len(q) == 4 and all(isinstance(x, (int, float)) for x in q)):
            return
        v.pose = (p, q)
        if _moved(v.flown, p, self.max_path_points):
            v.dirty = True
        stamp = Timestamp.from_epoch_secs(rx_s)
        self._tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=stamp, parent_frame_id="world", child_frame_id="ned",
                           translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=_NED_IN_WORLD),
            FrameTransform(timestamp=stamp, parent_frame_id="ned", child_frame_id=f"quadsil_{sysid}/base_link",
                           translation=Vector3(x=p[0], y=p[1], z=p[2]),
                           rotation=Quaternion(w=q[0], x=q[1], y=q[2], z=q[3])),  # body FRD -> NED
        ]), log_time=round(rx_s * 1e9))

    def _publish_scene(self) -> None:
        entities = []
        stamp = Timestamp.from_epoch_secs(time.time())
        for sysid, v in sorted(self._vehicles.items()):
            if v.pose is not None:
                entities.append(SceneEntity(
                    timestamp=stamp, frame_id=f"quadsil_{sysid}/base_link", id=f"vehicle_{sysid}", frame_locked=True,
                    cubes=[CubePrimitive(pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                                         size=_BODY_SIZE, color=Color(r=0.9, g=0.3, b=0.1, a=1.0))],
                ))
            if not v.dirty:
                continue
            v.dirty = False
            for name, path, color in (("reference", v.ref, Color(r=0.2, g=0.6, b=1.0, a=1.0)),
                                      ("flown", v.flown, Color(r=1.0, g=0.8, b=0.1, a=1.0))):
                if len(path) >= 2:
                    entities.append(SceneEntity(
                        timestamp=stamp, frame_id="ned", id=f"{name}_path_{sysid}",
                        lines=[LinePrimitive(points=[Point3(x=a, y=b, z=c) for a, b, c in path], thickness=2.0,
                                             scale_invariant=True, color=color,
                                             pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)))],
                    ))
        if entities:
            self._scene.log(SceneUpdate(entities=entities))
