"""pymavlink glue shared by the flight link and the built-in simulator.

MAVLink 2 needs ``MAVLINK20=1`` before pymavlink is imported (DESIGN.md §7), so every
module gets the dialect from here. Parsing works on whole datagrams: a frame cut at the
end of a datagram is counted and dropped, never glued to the next datagram.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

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


class Encoder:
    """Packs messages as one MAVLink 2 component, keeping its sequence number."""

    def __init__(self, sysid: int, compid: int) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav = self._mav  # the *_encode() factories live here

    def pack(self, msg: mavlink.MAVLink_message) -> bytes:
        buf = msg.pack(self._mav)
        self._mav.seq = (self._mav.seq + 1) % 256
        return bytes(buf)


@dataclass
class ParseResult:
    messages: list = field(default_factory=list)
    bad_frames: int = 0
    truncated_bytes: int = 0


class DatagramParser:
    """Parses whole datagrams with pymavlink's robust parser."""

    def __init__(self) -> None:
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True

    def _reset(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def parse(self, data: bytes) -> ParseResult:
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
        leftover = self._mav.buf_len()
        if leftover:
            result.truncated_bytes = leftover
            self._reset()
        elif self._mav.buf_index:
            self._reset()
        return result
