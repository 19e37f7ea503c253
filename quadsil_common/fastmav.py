"""Fast MAVLink 2 framing for the HIL hot path (simulator ⇄ autopilot), with pymavlink as the reference.

pymavlink's generic parser costs 10–16 µs a message (byte-wise state machine, header objects, per-call
dictionary look-ups) and its encoder 3–5 µs; at 250 Hz control and 40× real time the HIL link carries
≈ 10 000 exchanges of 2–5 messages a wall second, so both sides spend most of their time there. This module
does the same work with precompiled structs:

- :class:`FramePacker` packs the frames of one message type straight from values in wire order,
  byte-identical to ``msg.pack(codec)`` (trailing-zero truncation, CRC with crc_extra, the codec's sequence
  counter), ~1–3 µs a frame;
- :func:`pack_message` frames any pymavlink message object (its own generated code makes the payload, this
  module the header and CRC), byte-identical to ``msg.pack(codec)``, ~1.5 µs less a message;
- :class:`FrameDecoder` decodes a datagram of back-to-back MAVLink 2 frames of a few known message types
  into ordinary pymavlink message objects (same classes, fields, header, ``get_*`` methods), with the CRC
  checked, ~2 µs a frame. Anything else — another message type, MAVLink 1, a signed frame, garbage,
  a truncated frame or a bad CRC — makes :meth:`FrameDecoder.decode` return ``None`` so that the caller
  parses that datagram with pymavlink as before (same messages, same bad-packet accounting). The fast path
  only ever accepts what pymavlink would accept and returns what pymavlink would return.

The autopilot reads the simulator's sets with the jitted ``autopilot.hil_wire`` now; of :class:`FrameDecoder` it
uses the layouts (:meth:`FrameDecoder.layout`) that build the messages of the frames it keeps (:class:`LazyFrame`).
"""

from __future__ import annotations

import struct

from quadsil_common.mav import mavlink

MAGIC_V2 = mavlink.PROTOCOL_MARKER_V2  # 0xFD
HEADER_LEN_V2 = mavlink.HEADER_LEN_V2  # 10 bytes: magic, len, incompat, compat, seq, sys, comp, msgid (3)
CRC_LEN = 2
FRAME_OVERHEAD = HEADER_LEN_V2 + CRC_LEN

_mcrf4xx = getattr(mavlink, "mcrf4xx", None)  # fastcrc's C implementation, when pymavlink found it


def crc16(data: bytes) -> int:
    """CRC-16/MCRF4XX of MAVLink over ``data`` (header without magic + payload + crc_extra)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(data)
    return mavlink.x25crc(data).crc


class FramePacker:
    """MAVLink 2 frames of one message type packed straight from values in wire order; byte-identical to
    pymavlink's ``msg.pack(codec)`` (trailing zeros trimmed, CRC with crc_extra), and it counts ``codec.seq``.

    ``head_format`` + constant ``tail`` let a message whose last fields never change (ODOMETRY's covariances)
    pack only the varying head.
    """

    def __init__(self, msg_cls, codec, head_format: str | None = None, tail: bytes = b""):
        self._struct = struct.Struct(head_format or msg_cls.unpacker.format)
        self._tail = tail
        self._codec = codec
        msgid = msg_cls.id
        self._ids = bytes(
            (codec.srcSystem, codec.srcComponent, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)
        )
        self._crc_extra = bytes((msg_cls.crc_extra,))

    def pack(self, *values) -> bytes:
        payload = (self._struct.pack(*values) + self._tail).rstrip(b"\0") or b"\0"  # MAVLink 2 truncation
        codec = self._codec
        seq = codec.seq
        codec.seq = (seq + 1) & 0xFF
        frame = bytes((MAGIC_V2, len(payload), 0, 0, seq)) + self._ids + payload
        return frame + crc16(frame[1:] + self._crc_extra).to_bytes(2, "little")


class _PayloadCapture:
    """Stands in for ``MAVLink_message._pack``: keeps what the generated ``pack`` hands to it."""

    __slots__ = ("crc_extra", "payload")

    def __call__(self, mav, crc_extra, payload, force_mavlink1=False):  # noqa: ARG002 - pymavlink's signature
        self.crc_extra = crc_extra
        self.payload = payload
        return b""


_capture = _PayloadCapture()


def pack_message(msg, codec) -> bytes:
    """``msg.pack(codec)`` (MAVLink 2, trailing zeros trimmed, CRC with crc_extra), byte for byte, without
    pymavlink's per-message header objects and buffers. The payload still comes from the message class's own
    generated ``pack`` (arrays, char fields, extensions as pymavlink does them), captured before framing.
    Does not advance ``codec.seq`` (as ``msg.pack``). Signed links fall back to pymavlink.
    """
    if codec.signing.sign_outgoing:
        return msg.pack(codec)
    msg._pack = _capture  # an instance attribute shadows the method for this one call
    try:
        type(msg).pack(msg, codec)
    finally:
        del msg._pack
    payload = _capture.payload.rstrip(b"\0") or b"\0"  # MAVLink 2 truncation, at least one byte
    msgid = msg._header.msgId
    frame = bytes(
        (MAGIC_V2, len(payload), 0, 0, codec.seq, codec.srcSystem, codec.srcComponent,
         msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)
    ) + payload
    return frame + crc16(frame[1:] + bytes((_capture.crc_extra,))).to_bytes(2, "little")


class _Layout:
    """How to turn one message type's unpacked wire-order tuple into a pymavlink message object."""

    __slots__ = ("msgid", "size", "unpack", "crc_extra", "message")

    def __init__(self, cls):
        if any(t == "char" for t in cls.fieldtypes):
            raise ValueError(f"{cls.msgname}: char fields are not supported by the fast decoder")
        self.msgid = cls.id
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.crc_extra = bytes((cls.crc_extra,))
        # As pymavlink's decode: ``lengths`` per wire-order field, ``orders[i]`` = the wire field of
        # constructor argument i; arrays become lists. Generated once as straight-line code (like
        # namedtuple), because a generic loop over the fields costs more than the whole unpack.
        starts = []
        pos = 0
        for n in cls.lengths:
            starts.append(pos)
            pos += n
        args = []
        for o in cls.orders:
            s, n = starts[o], cls.lengths[o]
            args.append(f"t[{s}]" if n == 1 else f"list(t[{s}:{s + n}])")
        src = f"def message(payload):\n    t = unpack(payload)\n    return cls({', '.join(args)})\n"
        env = {"unpack": self.unpack, "cls": cls}
        exec(src, env)  # noqa: S102 - source built above from pymavlink's own field tables
        self.message = env["message"]


class LazyFrame:
    """A frame whose CRC was checked but whose message is built only when asked for (:meth:`message`)."""

    __slots__ = ("_layout", "_frame", "_msg")

    def __init__(self, layout: _Layout, frame: bytes):
        self._layout = layout
        self._frame = frame
        self._msg = None

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self._layout.msgid

    def message(self):
        if self._msg is None:
            self._msg = _build(self._layout, self._frame, 0, len(self._frame))
        return self._msg


_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)


def _build(lay: _Layout, data: bytes, i: int, end: int):
    """The pymavlink message of the CRC-checked frame ``data[i:end]``."""
    _magic, plen, _incompat, compat, seq, sysid, compid, _lo, _hi = _HEADER.unpack_from(data, i)
    payload = data[i + HEADER_LEN_V2 : end - CRC_LEN]
    if plen < lay.size:
        payload += bytes(lay.size - plen)  # MAVLink 2 trailing-zero truncation
    elif plen > lay.size:
        payload = payload[: lay.size]  # extension fields we do not know (pymavlink does the same)
    m = lay.message(payload)
    m._header = mavlink.MAVLink_header(lay.msgid, 0, compat, plen, seq, sysid, compid)
    m._msgbuf = data[i:end]
    m._crc = data[end - 2] | (data[end - 1] << 8)
    return m


class FrameDecoder:
    """Decoder of datagrams made only of unsigned MAVLink 2 frames of the given message classes.

    Messages of the ``lazy`` classes come back as :class:`LazyFrame` (CRC checked, built on demand): for
    what is not needed before the answer to the simulator goes out.
    """

    def __init__(self, msg_classes, lazy=()):
        self._layouts = {cls.id: _Layout(cls) for cls in msg_classes}
        self._lazy = frozenset(cls.id for cls in lazy)
        for mid in self._lazy:
            if mid not in self._layouts:
                raise ValueError(f"lazy message {mid} is not one of the decoded classes")

    def layout(self, msg_cls) -> _Layout:
        """How this decoder builds ``msg_cls`` (for a :class:`LazyFrame` of a frame checked elsewhere)."""
        return self._layouts[msg_cls.id]

    def decode(self, data: bytes) -> list | None:
        """The messages of ``data`` in order, or None when pymavlink must parse it (see the module doc)."""
        n = len(data)
        i = 0
        out = []
        layouts, lazy = self._layouts, self._lazy
        while i < n:
            if n - i < FRAME_OVERHEAD or data[i] != MAGIC_V2 or data[i + 2] != 0:  # incompat: signed, ...
                return None
            end = i + FRAME_OVERHEAD + data[i + 1]
            if end > n:
                return None
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
            lay = layouts.get(msgid)
            if lay is None or crc16(data[i + 1 : end - CRC_LEN] + lay.crc_extra) != (
                data[end - 2] | (data[end - 1] << 8)
            ):
                return None
            if msgid in lazy:
                out.append(LazyFrame(lay, data[i:end]))
            else:
                out.append(_build(lay, data, i, end))
            i = end
        return out


__all__ = ["FrameDecoder", "FramePacker", "LazyFrame", "crc16", "pack_message"]
