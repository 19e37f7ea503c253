"""MCAP recordings of the Zenoh telemetry: the writer the recorder uses and the reader `quadsil report` uses.

One file, `DIR/recording.mcap` (docs/telemetry.md, "Recording formats"): a channel per Zenoh key (topic
`quadsil/<sysid>/<topic>`, message encoding `json`) whose schema is its topic's JSON Schema from
`quadsil_common.schemas` (schema encoding `jsonschema`); each message is the published JSON verbatim,
`log_time` its receive time (unix ns), `publish_time` its simulated `t_s` (ns from t = 0) and `sequence` its
`tx_seq`. Liveliness goes on `quadsil/<sysid>/alive/<process>` channels (`{"kind": "put"|"delete"}`, schema
`quadsil.alive`). A payload that is not a JSON object, or a delete on a data key, goes on a channel of the same
topic without a schema whose message encoding says what it is, so that nothing received is dropped.

Chunks are zstd-compressed and closed at least every `flush_every_s` (0.5 s), so a recorder that is killed
leaves a file whose chunks up to the last half second are complete: `read_mcap` reads a file without its
summary (the end the writer never wrote) record by record and says what it recovered (`McapContents.notes`).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import orjson
from mcap.exceptions import InvalidMagic
from mcap.records import Channel, DataEnd, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from quadsil_common import schemas

MCAP_FILE = "recording.mcap"
META_NAME = "quadsil.meta"  # the MCAP metadata record that repeats meta.json (values are JSON text)
LIBRARY = "quadsil recorder"
DELETE_ENCODING = "quadsil/delete"  # message encoding of a delete on a data key (empty message)
_T_S = b'"t_s":'
_READ_LIMIT = 256 * 2**20  # a record longer than this is corruption, not data (the reader would allocate it)


def _key_topic(key: str) -> tuple[str, str]:
    """`quadsil/<sysid>/<topic...>` -> (sysid, topic); other keys -> ("_", key)."""
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == "quadsil":
        return parts[1], parts[2]
    return "_", key


def _sim_ns(payload: bytes, fallback: int) -> int:
    """The record's `t_s` as ns (the MCAP publish time), found without parsing the whole record."""
    i = payload.find(_T_S)
    if i < 0:
        return fallback
    j = i + len(_T_S)
    while j < len(payload) and payload[j] in b" \t":
        j += 1
    end = j
    while end < len(payload) and payload[end] in b"0123456789.eE+-":
        end += 1
    try:
        t = float(payload[j:end])
    except ValueError:
        return fallback
    return round(t * 1e9) if math.isfinite(t) and 0 <= t < 1e9 else fallback


class McapRecordingWriter:
    """Appends the telemetry samples to one MCAP file (not thread-safe: the recorder's writer thread owns it).

    `write_sample` / `write_alive` add a message; `maybe_flush()` closes the chunk when `flush_every_s` has
    passed (the recorder calls it whenever its queue runs empty); `close(meta)` writes the meta record, the
    summary and the footer. The file is created exclusively: an existing file is never truncated.
    """

    def __init__(self, path: str | Path, flush_every_s: float = 0.5, chunk_size: int = 1 << 20):
        self.path = Path(path)
        self._file: BinaryIO = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile="", library=LIBRARY)
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[tuple[str, str], int] = {}
        self.flush_every_s = flush_every_s
        self._last_flush = time.monotonic()
        self._pending = 0
        self.messages = 0
        self.closed = False

    def _schema(self, topic: str) -> int:
        name = schemas.schema_name(topic)
        sid = self._schema_ids.get(name)
        if sid is None:
            sid = self._schema_ids[name] = self._w.register_schema(name, schemas.ENCODING, schemas.schema_bytes(topic))
        return sid

    def _channel(self, key: str, encoding: str, schema_topic: str | None) -> int:
        cid = self._channel_ids.get((key, encoding))
        if cid is None:
            sysid, topic = _key_topic(key)
            sid = self._schema(schema_topic) if schema_topic is not None else 0
            meta = {"sysid": sysid, "topic": topic}
            cid = self._channel_ids[(key, encoding)] = self._w.register_channel(key, encoding, sid, meta)
        return cid

    def write_sample(self, rx_s: float, key: str, kind: str, payload: bytes, encoding: str,
                     tx_seq: int | None = None) -> None:
        """One data sample; a JSON object goes on the key's `json` channel, anything else beside it."""
        log_ns = round(rx_s * 1e9)
        _, topic = _key_topic(key)
        if kind != "put":
            cid, data, pub_ns = self._channel(key, DELETE_ENCODING, None), b"", log_ns
        elif _is_json_object(payload, encoding):
            cid, data, pub_ns = self._channel(key, "json", topic), payload, _sim_ns(payload, log_ns)
        else:
            cid, data, pub_ns = self._channel(key, encoding or "application/octet-stream", None), payload, log_ns
        seq = tx_seq if tx_seq is not None and 0 <= tx_seq < 2**32 else 0
        self._w.add_message(cid, log_ns, data, pub_ns, seq)
        self.messages += 1
        self._pending += 1

    def write_alive(self, rx_s: float, key: str, kind: str) -> None:
        """A liveliness event of `quadsil/<sysid>/alive/<process>`."""
        cid = self._channel(key, "json", schemas.ALIVE)
        ns = round(rx_s * 1e9)
        self._w.add_message(cid, ns, json.dumps({"kind": kind}).encode(), ns, 0)
        self.messages += 1
        self._pending += 1

    def maybe_flush(self, force: bool = False) -> None:
        """Close the open chunk and flush the file, at most every `flush_every_s` unless `force`."""
        now = time.monotonic()
        if self._pending and (force or now - self._last_flush >= self.flush_every_s):
            self._w.flush()
            self._pending = 0
            self._last_flush = now

    def close(self, meta: dict[str, Any] | None = None) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            if meta is not None:
                self._w.add_metadata(META_NAME, {k: json.dumps(v) for k, v in meta.items()})
            self._w.finish()
        finally:
            self._file.close()


def _is_json_object(payload: bytes, encoding: str) -> bool:
    if not (encoding.startswith("application/json") or encoding.startswith("text/json")):
        return False
    try:  # strict JSON only (as sample_line): orjson is ~6x faster, and a deep nesting is no RecursionError
        return isinstance(orjson.loads(payload), dict)
    except orjson.JSONDecodeError:
        return False


# --- reading ------------------------------------------------------------------------------------------------


@dataclass
class McapContents:
    """What `read_mcap` could read: per channel topic its `(log_time_s, record)` list (JSON channels),
    liveliness events, the meta record, the schemas by name, and notes on what it could not read."""

    path: Path
    samples: dict[str, list[tuple[float, dict]]] = field(default_factory=dict)
    alive: dict[str, list[tuple[float, bool]]] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)
    schemas: dict[str, dict] = field(default_factory=dict)  # schema name -> parsed JSON Schema
    channel_schema: dict[str, str] = field(default_factory=dict)  # JSON channel topic -> its schema's name
    other: dict[str, int] = field(default_factory=dict)  # "<topic> (<encoding>)" -> messages not JSON records
    messages: int = 0
    complete: bool = False  # the summary and footer were read: the writer closed the file
    notes: list[str] = field(default_factory=list)


def read_mcap(path: str | Path) -> McapContents:
    """Every message of an MCAP recording, in file order, also of a file whose writer was killed.

    A file without its end (no DataEnd/footer), or cut inside a record, is read up to the last complete
    record; `notes` says how many messages were read and up to which time. Never raises for a damaged file
    (only OSError when it cannot be opened).
    """
    path = Path(path)
    out = McapContents(path)
    channels: dict[int, Channel] = {}
    schema_names: dict[int, str] = {}
    size = path.stat().st_size
    last_ns = None
    with open(path, "rb") as f:
        reader = StreamReader(f, record_size_limit=_READ_LIMIT)
        try:
            for r in reader.records:
                if isinstance(r, Schema):
                    schema_names[r.id] = r.name
                    if r.encoding == schemas.ENCODING and r.name not in out.schemas:
                        try:
                            out.schemas[r.name] = json.loads(r.data)
                        except ValueError:
                            out.notes.append(f"{path.name}: schema {r.name!r} is not JSON")
                elif isinstance(r, Channel):
                    channels[r.id] = r
                    if r.message_encoding == "json" and r.schema_id in schema_names:
                        out.channel_schema[r.topic] = schema_names[r.schema_id]
                elif isinstance(r, Message):
                    out.messages += 1
                    last_ns = r.log_time
                    _take(out, channels.get(r.channel_id), r, schema_names)
                elif isinstance(r, Metadata) and r.name == META_NAME:
                    out.meta = {k: _json_or_text(v) for k, v in r.metadata.items()}
                elif isinstance(r, (DataEnd, Footer)):
                    out.complete = isinstance(r, Footer) or out.complete
        except Exception as e:  # noqa: BLE001 - McapError, EOFError, struct.error, zstd's and lz4's own types
            # a file cut by a killed recorder, or damaged: keep what was read
            if isinstance(e, InvalidMagic):
                out.notes.append(f"{path.name}: not an MCAP file ({size} bytes; {e})"[:400])
                return out
            when = f", the last received at unix {last_ns / 1e9:.3f} s" if last_ns is not None else ""
            out.notes.append(
                f"{path.name}: not closed by its recorder (killed?): read {out.messages} messages of the"
                f" {size}-byte file{when}; what follows is cut off ({type(e).__name__}: {e})"[:400]
            )
            return out
    if not out.complete:
        out.notes.append(f"{path.name}: no footer: read {out.messages} messages, the file may be incomplete")
    return out


def _json_or_text(v: str) -> Any:
    try:
        return json.loads(v)
    except ValueError:
        return v


def _take(out: McapContents, ch: Channel | None, m: Message, schema_names: dict[int, str]) -> None:
    if ch is None:
        out.other["? (message of an unknown channel)"] = out.other.get("? (message of an unknown channel)", 0) + 1
        return
    rx_s = m.log_time / 1e9
    if ch.message_encoding == "json" and schema_names.get(ch.schema_id) == schemas.schema_name(schemas.ALIVE):
        try:
            kind = json.loads(m.data).get("kind")
        except (ValueError, AttributeError):
            kind = None
        out.alive.setdefault(ch.topic, []).append((rx_s, kind == "put"))
        return
    if ch.message_encoding == "json":
        try:
            rec = json.loads(m.data)
        except ValueError:
            rec = None
        if isinstance(rec, dict):
            out.samples.setdefault(ch.topic, []).append((rx_s, rec))
            return
    name = f"{ch.topic} ({ch.message_encoding or 'no encoding'})"
    out.other[name] = out.other.get(name, 0) + 1
