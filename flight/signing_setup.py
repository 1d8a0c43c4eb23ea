"""Giving a vehicle its MAVLink 2 signing key: SETUP_SIGNING over the link, then proof that it signs with it.

PX4 keeps the key it is sent (mavlink_sign_control, after v1.16.0; v1.16.0 has no signing). It takes the first
key unsigned; once it has one, a new key must come signed with the old one, and only signed frames reach it.
Send it over a link you trust (USB, or the bench): the key travels in clear (docs/flight.md#signing).
"""

from __future__ import annotations

import asyncio
import time

from flight.io import LinkUrl, MavTransport
from flight.mavlink_io import COMPANION_COMPID, DatagramParser, Encoder, StreamParser, mavlink, new_signing

M = mavlink


def _where(url: LinkUrl) -> str:
    return url.device if url.scheme == "serial" else f"{url.scheme}://{url.host}:{url.port}"


async def install_signing_key(url: LinkUrl, sysid: int, key_hex: str, old_key_hex: str = "",
                              timeout_s: float = 10.0) -> str:
    """Send ``key_hex`` to vehicle ``sysid`` and wait until its frames verify with it. Returns what happened in
    one line; raises TimeoutError (one line) if the vehicle is silent or never signs with the new key."""
    key = bytes.fromhex(key_hex)
    old = new_signing(bytes.fromhex(old_key_hex), 3) if old_key_hex else None
    enc = Encoder(sysid, COMPANION_COMPID, old)
    check = (StreamParser if url.scheme == "serial" else DatagramParser)(new_signing(key, 4))
    seen = {"heartbeat": False, "signed": 0}

    def on_bytes(data: bytes, _now: float) -> None:
        for m in check.parse(data).messages:
            if m.get_srcSystem() != sysid:
                continue
            if m.get_type() == "HEARTBEAT":  # passes any check (PX4's allowlist): proves the link only
                seen["heartbeat"] = True
            elif m.get_header().incompat_flags & 1:  # passed the new key's check: signed with it
                seen["signed"] += 1

    link = MavTransport(url)
    await link.open(on_bytes)
    try:
        deadline = time.monotonic() + timeout_s
        while not seen["heartbeat"]:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no HEARTBEAT from system {sysid} on {_where(url)} in {timeout_s:g} s")
            link.send(enc.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID,
                                                           0, 0, M.MAV_STATE_ACTIVE, 3)))
            await asyncio.sleep(0.2)
        stamp = new_signing(key, 0).timestamp  # the vehicle's next timestamp starts at the wall clock
        while seen["signed"] < 3:
            if time.monotonic() > deadline:
                why = "it kept its old key (a key change must be signed: --old-key)" if not old else \
                    "its firmware may have no MAVLink signing (PX4 v1.16.0 and older)"
                raise TimeoutError(f"system {sysid} does not sign with the new key after SETUP_SIGNING: {why}")
            link.send(enc.pack(M.MAVLink_setup_signing_message(sysid, M.MAV_COMP_ID_AUTOPILOT1, list(key), stamp)))
            await asyncio.sleep(0.5)
        return f"system {sysid} on {_where(url)} signs with the new key ({seen['signed']} signed frames verified)"
    finally:
        link.close()
