"""pymavlink glue shared by the flight link and the built-in simulator.

MAVLink 2 needs ``MAVLINK20=1`` before pymavlink is imported (docs/design.md §7), so every
module gets the dialect from here. Parsing works on whole datagrams: a frame cut at the
end of a datagram is counted and dropped, never glued to the next datagram.
"""

from __future__ import annotations

import hashlib
import os
import struct
import time
from collections import Counter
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

# MAVLink 2 signing (the MAVLink spec's "Message signing"; PX4's mavlink_sign_control, after v1.16.0):
# timestamps count 10 us from 2015-01-01 00:00 UTC; a new stream may start at most a minute behind the newest
# timestamp seen; with a key, unsigned frames are refused except these (PX4's allowlist)
SIGNING_EPOCH_UNIX_S = 1420070400
SIGNING_NEW_STREAM_LAG = 6_000_000  # 60 s in 10 us units
SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature
UNSIGNED_ACCEPTED = frozenset({mavlink.MAVLINK_MSG_ID_HEARTBEAT, mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
_IFLAG_SIGNED = 0x01

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that bypasses checks
COMPANION_COMPID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191


def px4_custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def decode_px4_custom_mode(custom_mode: int) -> tuple[int, int]:
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF


def signing_timestamp(unix_s: float) -> int:
    """MAVLink signing time: 10 us units since 2015-01-01 UTC."""
    return max(1, int((unix_s - SIGNING_EPOCH_UNIX_S) * 100_000))


def new_signing(key: bytes, link_id: int, unix_s: float | None = None) -> mavlink.MAVLinkSigning:
    """One endpoint's signing state, shared by its encoder and its parser: the key, the link id, the next
    timestamp (from the wall clock, so a restarted sender is not taken for a replay) and the streams seen."""
    if len(key) != 32:
        raise ValueError("a MAVLink signing key is 32 bytes")
    s = mavlink.MAVLinkSigning()
    s.secret_key = bytes(key)
    s.link_id = link_id & 0xFF
    s.sign_outgoing = True
    s.timestamp = signing_timestamp(time.time() if unix_s is None else unix_s)
    s.allow_unsigned_callback = lambda _mav, msgid: msgid in UNSIGNED_ACCEPTED
    return s


def read_signing_key(key_hex: str, key_file: str) -> str:
    """A config's MAVLink signing key as 64 hex chars (empty: none), from its hex or its file; ValueError in one
    line naming the setting or the file."""
    if key_hex and key_file:
        raise ValueError("give the signing key's hex or its file, not both")
    text, where = key_hex, "signing key"
    if key_file:
        where = f"signing key file {key_file}"
        try:
            with open(os.path.expanduser(key_file)) as f:
                text = f.read().strip()
        except OSError as e:
            raise ValueError(f"{where}: {e.strerror or e}") from None
    if text:
        try:
            ok = len(bytes.fromhex(text)) == 32
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"{where}: not 64 hex characters (a 32-byte MAVLink signing key)")
    return text


def write_signing_key(path, *, force: bool = False) -> str:
    """A new random MAVLink signing key in ``path`` (0600, 64 hex chars); refuses to overwrite unless forced."""
    if os.path.exists(path) and not force:
        raise ValueError(f"{path}: exists; pass --force to replace it")
    key = os.urandom(32).hex()
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(key + "\n")
    os.chmod(path, 0o600)
    return key


def _signature(key: bytes, signed_part: bytes) -> bytes:
    return hashlib.sha256(key + signed_part).digest()[:6]


def check_signature(signing: mavlink.MAVLinkSigning, frame, sysid: int, compid: int) -> str | None:
    """The MAVLink C library's check of one signed frame (signature first, then the stream's timestamp), as PX4
    runs it: None if accepted (the stream's and the endpoint's timestamps move on), else the reason. pymavlink's
    own check records a stream's timestamp before it checks the signature, so one forged frame with a future
    timestamp would lock the stream out; this one does not."""
    frame = bytes(frame)
    if _signature(signing.secret_key, frame[:-6]) != frame[-6:]:
        return "bad_signature"
    link_id = frame[-13]
    stamp = int.from_bytes(frame[-12:-6], "little")
    key = (link_id, sysid, compid)
    last = signing.stream_timestamps.get(key)
    if last is None:
        if stamp + SIGNING_NEW_STREAM_LAG < signing.timestamp:
            return "stale_stream"
    elif stamp <= last:
        return "replay"
    signing.stream_timestamps[key] = stamp
    signing.timestamp = max(signing.timestamp, stamp)
    return None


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

    def __init__(self, sysid: int, compid: int, signing: mavlink.MAVLinkSigning | None = None) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav = self._mav  # the *_encode() factories live here
        self.sysid = sysid
        self.compid = compid
        self.set_signing(signing)

    def set_signing(self, signing: mavlink.MAVLinkSigning | None) -> None:
        """Sign every frame from now on with this state (None: unsigned)."""
        self._mav.signing = signing if signing is not None else mavlink.MAVLinkSigning()
        self.signed = signing is not None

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
        header = _HEADER_V2.pack(253, len(payload), _IFLAG_SIGNED if self.signed else 0, 0, mav.seq, self.sysid,
                                 self.compid, msgid & 0xFFFF, msgid >> 16)
        mav.seq = (mav.seq + 1) % 256
        body = header + payload
        frame = body + struct.pack("<H", _crc16(body[1:] + bytes((crc_extra,))))
        if not self.signed:
            return frame
        sg = mav.signing
        frame += struct.pack("<BQ", sg.link_id, sg.timestamp)[:7]
        sg.timestamp += 1
        return frame + _signature(sg.secret_key, frame)


@dataclass
class ParseResult:
    messages: list = field(default_factory=list)
    bad_frames: int = 0
    truncated_bytes: int = 0
    # frames refused by signing, by reason: unsigned, bad_signature, replay, stale_stream
    refused: Counter = field(default_factory=Counter)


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


class _SigningMAVLink(mavlink.MAVLink):
    """pymavlink's parser with the C library's signature check (``check_signature`` above), counting refusals."""

    def __init__(self) -> None:
        super().__init__(None)
        self.refused: Counter = Counter()
        self._why: str | None = None

    def check_signature(self, msgbuf, srcSystem: int, srcComponent: int) -> bool:  # noqa: N803 (pymavlink's)
        self._why = check_signature(self.signing, msgbuf, srcSystem, srcComponent)
        return self._why is None


def _allow_unsigned(mav: _SigningMAVLink, msgid: int) -> bool:
    """pymavlink's hook for a frame without a valid signature: PX4's allowlist, the rest counted by reason."""
    why, mav._why = mav._why or "unsigned", None
    if msgid in UNSIGNED_ACCEPTED:
        return True
    mav.refused[why] += 1
    return False


class _RobustParser:
    """pymavlink's byte-wise parser in robust mode; subclasses decide what happens to a partial frame.

    With a signing state (``set_signing``) only validly signed frames pass, and PX4's unsigned allowlist;
    without one, signed frames are taken unchecked, as PX4 v1.16 (no signing) and pymavlink without a key do.
    """

    def __init__(self, signing: mavlink.MAVLinkSigning | None = None) -> None:
        self._mav = _SigningMAVLink()
        self._mav.robust_parsing = True
        self.signing: mavlink.MAVLinkSigning | None = None
        self.set_signing(signing)

    def set_signing(self, signing: mavlink.MAVLinkSigning | None) -> None:
        self.signing = signing
        if signing is not None:
            signing.allow_unsigned_callback = _allow_unsigned
            self._mav.signing = signing
        else:
            self._mav.signing = mavlink.MAVLinkSigning()

    def _reset(self) -> None:
        self._mav.buf = bytearray()
        self._mav.buf_index = 0
        self._mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def _robust(self, data: bytes) -> ParseResult:
        result = ParseResult()
        refused = self._mav.refused
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises on some malformed headers even in robust mode
            self._reset()
            result.bad_frames = 1
            return result
        for m in msgs:
            if isinstance(m, mavlink.MAVLink_bad_data):
                if m.reason != "Invalid signature":  # counted by reason in ``refused``
                    result.bad_frames += 1
            else:
                result.messages.append(m)
        if refused:
            result.refused, self._mav.refused = refused, Counter()
        return result


class DatagramParser(_RobustParser):
    """Parses whole datagrams.

    Datagrams made only of MAVLink 2 frames of numeric messages (the setpoint and telemetry streams), signed or
    not, are decoded here with struct and pymavlink's C CRC, several times faster than pymavlink's byte-wise
    parser; anything else (MAVLink 1, strings, damage) goes through pymavlink's robust parser, so results are
    the same.
    """

    def _fast(self, data: bytes) -> ParseResult | None:
        if _crc16 is None:
            return None
        frames = []
        o, end = 0, len(data)
        while o < end:  # every frame must fit the fast path before any signature is checked (that has effects)
            if end - o < 12 or data[o] != 253 or data[o + 2] & ~_IFLAG_SIGNED:
                return None
            mlen = data[o + 1]
            crc_at = o + 10 + mlen
            stop = crc_at + 2 + (SIGNATURE_LEN if data[o + 2] & _IFLAG_SIGNED else 0)
            if stop > end:
                return None
            msgid = data[o + 7] | (data[o + 8] << 8) | (data[o + 9] << 16)
            dec = _decoder(msgid)
            if dec is None or _crc16(data[o + 1:crc_at] + bytes((dec[2],))) != data[crc_at] | (data[crc_at + 1] << 8):
                return None
            frames.append((o, crc_at, stop, msgid, dec))
            o = stop
        res = ParseResult()
        signing = self.signing
        for o, crc_at, stop, msgid, (cls, unpacker, _, slices) in frames:
            if signing is not None:
                signed = stop > crc_at + 2
                why = check_signature(signing, data[o:stop], data[o + 5], data[o + 6]) if signed else "unsigned"
                if why is not None and msgid not in UNSIGNED_ACCEPTED:
                    res.refused[why] += 1
                    continue
            mlen = data[o + 1]
            payload = data[o + 10:crc_at]
            if mlen < unpacker.size:
                payload = payload + bytes(unpacker.size - mlen)
            elif mlen > unpacker.size:
                payload = payload[:unpacker.size]
            t = unpacker.unpack(payload)
            m = cls(*[t[a] if not n else list(t[a:a + n]) for a, n in slices])
            m._header = mavlink.MAVLink_header(msgid, data[o + 2], data[o + 3], mlen, data[o + 4], data[o + 5],
                                               data[o + 6])
            res.messages.append(m)
        return res

    def parse(self, data: bytes) -> ParseResult:
        fast = self._fast(data)
        if fast is not None:
            return fast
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
