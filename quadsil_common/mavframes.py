"""A datagram's MAVLink frames located and CRC-checked without decoding them.

A ground-station script that reads a few message types of the ~280 a simulated second a vehicle streams spends
most of its time in pymavlink decoding messages it never looks at (a demo flight's script: 4.7-5.7 CPU s of its
main thread for ~54 000 messages, ~90 µs each, mostly pymavlink's parse, decode and bookkeeping). :func:`frames`
finds the frames of one UDP datagram, checks each frame's CRC-16/MCRF4XX with its message's ``crc_extra`` and
reports where each lies and its message id (~1 µs for a one-frame datagram), so that the caller decodes only the
types it wants and keeps the others' bytes as they came (a .tlog).

It accepts only a datagram that is exactly a sequence of whole, valid frames — MAVLink 2 (signed or not) or
MAVLink 1 — of messages the dialect knows; anything else (garbage, a bad CRC, a truncated frame, an unknown
message id, an incompatibility flag other than signing) returns None and the caller parses that datagram with
pymavlink, so bad input is counted exactly as pymavlink counts it. The CRC is fastcrc's (a pymavlink
dependency, its own ``x25crc``): no JIT, so a script's first datagram costs no compilation or cache load.
"""

from __future__ import annotations

import re
import struct

from fastcrc.crc16 import mcrf4xx

from quadsil_common.mav import mavlink


def crc_extras(dialect=mavlink) -> dict[int, bytes]:
    """Each message id's ``crc_extra`` byte in ``dialect`` (a pymavlink dialect module: the decoder's)."""
    return {msgid: bytes([cls.crc_extra]) for msgid, cls in dialect.mavlink_map.items()}


_EXTRA = crc_extras()


def field_offsets(field: str, dialect=mavlink) -> dict[int, int]:
    """Message id → byte offset of ``field`` in the payload (wire order), for each message of ``dialect`` that has
    it: pymavlink's struct format holds one item per field in wire order (``4f`` an array, ``50s`` a string)."""
    out = {}
    for msgid, cls in dialect.mavlink_map.items():
        if field not in cls.ordered_fieldnames:
            continue
        fmt = cls.unpacker.format
        items = re.findall(r"(\d*)([a-zA-Z])", fmt.decode() if isinstance(fmt, bytes) else fmt)
        if len(items) != len(cls.ordered_fieldnames):  # pragma: no cover - a layout this reading does not know
            continue
        k = cls.ordered_fieldnames.index(field)
        out[msgid] = sum(struct.calcsize("<" + n + t) for n, t in items[:k])
    return out


def payload_u32(data: bytes, start: int, offset: int) -> int:
    """The uint32 at ``offset`` in the payload of the frame at ``start`` (MAVLink 2 or 1): bytes that MAVLink 2
    truncation cut from the payload's end read as zeros, as pymavlink restores them."""
    head = 10 if data[start] == _V2 else 6
    p = start + head + offset
    avail = min(max(data[start + 1] - offset, 0), 4)
    return int.from_bytes(data[p : p + avail], "little")


def source_system(data: bytes, start: int) -> int:
    """The sender's system id of the frame at ``start``."""
    return data[start + (5 if data[start] == _V2 else 3)]
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01  # MAVLINK_IFLAG_SIGNED: a 13-byte signature block follows the CRC
_SIGNATURE_LEN = 13


def frames(data: bytes, extras: dict[int, bytes] = _EXTRA) -> list[tuple[int, int, int]] | None:
    """(start, end, message id) of each frame of ``data`` (the signature block within its span), or None
    where pymavlink must parse the datagram (module doc). ``extras``: :func:`crc_extras` of the decoder's
    dialect (by default the project's, :mod:`quadsil_common.mav`)."""
    out = []
    i, n = 0, len(data)
    while i < n:
        magic = data[i]
        if magic == _V2:  # magic len incompat compat seq sys comp id[3] payload crc[2] (signature[13])
            if n - i < 12:
                return None
            incompat = data[i + 2]
            if incompat & ~_SIGNED:
                return None
            crc_end = i + 12 + data[i + 1]
            end = crc_end + (_SIGNATURE_LEN if incompat & _SIGNED else 0)
            msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif magic == _V1:  # magic len seq sys comp id payload crc[2]
            if n - i < 8:
                return None
            crc_end = end = i + 8 + data[i + 1]
            msgid = data[i + 5]
        else:
            return None
        if end > n:
            return None
        extra = extras.get(msgid)
        if extra is None or mcrf4xx(data[i + 1 : crc_end - 2] + extra) != data[crc_end - 2] | (data[crc_end - 1] << 8):
            return None
        out.append((i, end, msgid))
        i = end
    return out
