"""Fast MAVLink 2 framing for the hot paths (the HIL link, telemetry), byte-identical to pymavlink's.

pymavlink's generic parser costs 10–16 µs a message (byte-wise state machine, header objects, per-call
dictionary look-ups) and its encoder 3–5 µs; at 250 Hz control and 40× real time the HIL link carries
≈ 10 000 exchanges of 2–5 messages a wall second, so both sides would spend most of their time there. This
module does the same work with precompiled structs:

- :class:`FramePacker` packs the frames of one message type straight from values in wire order,
  byte-identical to ``msg.pack(codec)`` (trailing-zero truncation, CRC with crc_extra, the codec's sequence
  counter), ~1–3 µs a frame;
- :func:`pack_message` frames any pymavlink message object (its own generated code makes the payload, this
  module the header and CRC), byte-identical to ``msg.pack(codec)``, ~1.5 µs less a message;
- :class:`LazyFrame` holds a frame whose CRC was checked elsewhere (the autopilot's jitted ``autopilot.hil_wire``)
  and builds the ordinary pymavlink message object (same class, fields, header, ``get_*`` methods) only when
  asked, through its type's :class:`MessageLayout`; :func:`decode_frame` builds it at once (a GCS script's
  wanted messages, their CRC checked by :mod:`quadsil_common.mavframes`).
"""

from __future__ import annotations

import struct
import sys

from quadsil_common.mav import mavlink
from quadsil_common.signing import IFLAG_SIGNED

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
    pack only the varying head. With ``signer`` (a :class:`~quadsil_common.signing.LinkSigner`) every frame is
    signed: incompat flag 0x01, the CRC over that header, then the signature block (docs/security.md#signing).
    """

    def __init__(self, msg_cls, codec, head_format: str | None = None, tail: bytes = b"", signer=None):
        self._struct = struct.Struct(head_format or msg_cls.unpacker.format)
        self._tail = tail
        self._codec = codec
        self._signer = signer
        self._incompat = IFLAG_SIGNED if signer is not None else 0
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
        frame = bytes((MAGIC_V2, len(payload), self._incompat, 0, seq)) + self._ids + payload
        frame += crc16(frame[1:] + self._crc_extra).to_bytes(2, "little")
        if self._signer is not None:
            return self._signer.sign(frame)
        return frame


class _PayloadCapture:
    """Stands in for ``MAVLink_message._pack``: keeps what the generated ``pack`` hands to it."""

    __slots__ = ("crc_extra", "payload")

    def __call__(self, mav, crc_extra, payload, force_mavlink1=False):  # noqa: ARG002 - pymavlink's signature
        self.crc_extra = crc_extra
        self.payload = payload
        return b""


_capture = _PayloadCapture()


def pack_message(msg, codec, signer=None) -> bytes:
    """``msg.pack(codec)`` (MAVLink 2, trailing zeros trimmed, CRC with crc_extra), byte for byte, without
    pymavlink's per-message header objects and buffers. The payload still comes from the message class's own
    generated ``pack`` (arrays, char fields, extensions as pymavlink does them), captured before framing.
    Does not advance ``codec.seq`` (as ``msg.pack``). With ``signer`` the frame is signed (as
    :class:`FramePacker`); a codec set up for pymavlink's own signing falls back to pymavlink.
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
        (MAGIC_V2, len(payload), 0 if signer is None else IFLAG_SIGNED, 0, codec.seq, codec.srcSystem,
         codec.srcComponent, msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16)
    ) + payload
    frame += crc16(frame[1:] + bytes((_capture.crc_extra,))).to_bytes(2, "little")
    return frame if signer is None else signer.sign(frame)


class MessageLayout:
    """How to turn one message type's unpacked wire-order tuple into a pymavlink message object."""

    __slots__ = ("msgid", "size", "unpack", "message", "header")

    def __init__(self, cls):
        if any(t == "char" for t in cls.fieldtypes):
            raise ValueError(f"{cls.msgname}: char fields are not supported by MessageLayout")
        self.msgid = cls.id
        self.header = sys.modules[cls.__module__].MAVLink_header  # the message's own dialect's header class
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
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

    def __init__(self, layout: MessageLayout, frame: bytes):
        self._layout = layout
        self._frame = frame
        self._msg = None

    def get_msgId(self) -> int:  # noqa: N802 - pymavlink's name
        return self._layout.msgid

    def message(self):
        if self._msg is None:
            self._msg = _build(self._layout, self._frame)
        return self._msg


_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid (24 bits)


def _build(lay: MessageLayout, frame: bytes):
    """The pymavlink message of the CRC-checked ``frame``."""
    _magic, plen, incompat, compat, seq, sysid, compid, _lo, _hi = _HEADER.unpack_from(frame)
    payload = frame[HEADER_LEN_V2 : HEADER_LEN_V2 + plen]  # a signed frame's signature block follows the CRC
    if plen < lay.size:
        payload += bytes(lay.size - plen)  # MAVLink 2 trailing-zero truncation
    elif plen > lay.size:
        payload = payload[: lay.size]  # extension fields we do not know (pymavlink does the same)
    m = lay.message(payload)
    m._header = lay.header(lay.msgid, incompat, compat, plen, seq, sysid, compid)
    m._msgbuf = frame
    m._crc = frame[HEADER_LEN_V2 + plen] | (frame[HEADER_LEN_V2 + plen + 1] << 8)
    return m


def decode_frame(lay: MessageLayout, frame: bytes):
    """What pymavlink's ``MAVLink.decode(bytearray(frame))`` returns for ``frame``, an unsigned MAVLink 2 frame of
    ``lay``'s type whose CRC was checked (:func:`quadsil_common.mavframes.frames`) by a parser without signing
    set up: the same class, fields, header, ``_msgbuf`` (a bytearray), ``_payload`` and ``_crc``, at ~1/5 of
    the cost (no second CRC, no signing checks, the payload unpacked by straight-line code)."""
    m = _build(lay, frame)
    m._msgbuf = buf = bytearray(frame)
    m._payload = buf[6:-2]  # as pymavlink slices it (msgbuf[6 : -(2 + signature_len)])
    m._signed = False
    return m


__all__ = ["FramePacker", "LazyFrame", "MessageLayout", "crc16", "decode_frame", "pack_message"]
