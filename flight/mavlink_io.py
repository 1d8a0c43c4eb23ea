"""pymavlink glue shared by the flight link and the built-in simulator.

MAVLink 2 needs ``MAVLINK20=1`` before pymavlink is imported (docs/design.md §7), so every
module gets the dialect from here. Parsing works on whole datagrams: a frame cut at the
end of a datagram is counted and dropped, never glued to the next datagram.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

# pymavlink's C CRC (fastcrc) when installed, else None and pack_fields falls back to pack()
_crc16 = getattr(mavlink, "mcrf4xx", None)

# PX4 custom_mode encoding: main_mode << 16 | sub_mode << 24.
PX4_MAIN_MANUAL = 1
PX4_MAIN_ALTCTL = 2
PX4_MAIN_POSCTL = 3
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_TAKEOFF = 2
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_MISSION = 4
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that bypasses checks
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


_HEADER_V2 = struct.Struct("<BBBBBBBHB")
_LAYOUTS: dict[type, tuple] = {}


def _layout(cls) -> tuple:
    lay = _LAYOUTS.get(cls)
    if lay is None:
        order = [cls.fieldnames.index(n) for n in cls.ordered_fieldnames]
        lay = (tuple(zip(order, cls.array_lengths)), cls.unpacker, cls.crc_extra, cls.id)
        _LAYOUTS[cls] = lay
    return lay


class Encoder:
    """Packs messages as one MAVLink 2 component, keeping its sequence number."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav = self._mav  # the *_encode() factories live here
        self.sysid = sysid
        self.compid = compid

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)

    def pack_fields(self, cls, *values) -> bytes:
        """Same bytes as ``pack(cls(*values))`` for numeric messages, at a fraction of the cost.

        Used for the high-rate telemetry streams; ``values`` in the constructor's order.
        """
        if _crc16 is None:
            return self.pack(cls(*values))
        fields, unpacker, crc_extra, msgid = _layout(cls)
        flat: list = []
        for idx, alen in fields:
            if alen:
                flat.extend(values[idx])
            else:
                flat.append(values[idx])
        payload = unpacker.pack(*flat).rstrip(b"\0") or b"\0"
        mav = self._mav
        header = _HEADER_V2.pack(253, len(payload), 0, 0, mav.seq, self.sysid, self.compid, msgid & 0xFFFF,
                                 msgid >> 16)
        mav.seq = (mav.seq + 1) % 256
        body = header + payload
        return body + struct.pack("<H", _crc16(body[1:] + bytes((crc_extra,))))


@dataclass
class ParseResult:
    messages: list = field(default_factory=list)
    bad_frames: int = 0
    truncated_bytes: int = 0


_DECODERS: dict[int, tuple | None] = {}


def _decoder(msgid: int) -> tuple | None:
    """(class, unpacker, crc_extra, field slices) for numeric messages; None where pymavlink must decode."""
    if msgid in _DECODERS:
        return _DECODERS[msgid]
    cls = mavlink.mavlink_map.get(msgid)
    dec = None
    if cls is not None and "s" not in cls.unpacker.format and "c" not in cls.unpacker.format:
        starts, pos = {}, 0
        for name, alen in zip(cls.ordered_fieldnames, cls.array_lengths):
            starts[name] = (pos, alen)
            pos += alen or 1
        dec = (cls, cls.unpacker, cls.crc_extra, [starts[n] for n in cls.fieldnames])
    _DECODERS[msgid] = dec
    return dec


class _RobustParser:
    """pymavlink's byte-wise parser in robust mode; subclasses decide what happens to a partial frame."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def _reset(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _robust(self, data: bytes) -> ParseResult:
        result = ParseResult()
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed headers even in robust mode
            self._reset()
            result.bad_frames = 1
            return result
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                result.bad_frames += 1
            else:
                result.messages.append(m)
        return result


class DatagramParser(_RobustParser):
    """Parses whole datagrams.

    Datagrams made only of unsigned MAVLink 2 frames of numeric messages (the setpoint and
    telemetry streams) are decoded here with struct and pymavlink's C CRC, several times
    faster than pymavlink's byte-wise parser; anything else (MAVLink 1, signed frames,
    strings, damage) goes through pymavlink's robust parser, so results are the same.
    """

    def _fast(self, data: bytes) -> list | None:
        if _crc16 is None:
            return None
        out = []
        o, end = 0, len(data)
        while o < end:
            if end - o < 12 or data[o] != 253 or data[o + 2] != 0:
                return None
            mlen = data[o + 1]
            stop = o + 12 + mlen
            if stop > end:
                return None
            msgid = data[o + 7] | (data[o + 8] << 8) | (data[o + 9] << 16)
            dec = _decoder(msgid)
            if dec is None:
                return None
            cls, unpacker, crc_extra, slices = dec
            if _crc16(data[o + 1:o + 10 + mlen] + bytes((crc_extra,))) != data[stop - 2] | (data[stop - 1] << 8):
                return None
            payload = data[o + 10:o + 10 + mlen]
            if mlen < unpacker.size:
                payload = payload + bytes(unpacker.size - mlen)
            elif mlen > unpacker.size:
                payload = payload[:unpacker.size]
            t = unpacker.unpack(payload)
            m = cls(*[t[a] if not n else list(t[a:a + n]) for a, n in slices])
            m._header = mavlink.MAVLink_header(msgid, 0, data[o + 3], mlen, data[o + 4], data[o + 5], data[o + 6])
            out.append(m)
            o = stop
        return out

    def parse(self, data: bytes) -> ParseResult:
        fast = self._fast(data)
        if fast is not None:
            return ParseResult(messages=fast)
        result = self._robust(data)
        leftover = self._mav.buf_len()
        if leftover:
            result.truncated_bytes = leftover
            self._reset()
        elif self._mav.buf_index:
            self._reset()
        return result


class StreamParser(_RobustParser):
    """Parses a byte stream (serial): a frame cut at the end of a chunk is kept for the next."""

    def parse(self, data: bytes) -> ParseResult:
        return self._robust(data)
