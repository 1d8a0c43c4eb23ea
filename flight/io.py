"""Asyncio adapters that carry a flight session's MAVLink bytes: UDP in/out and serial.

``udpin://HOST:PORT`` binds HOST:PORT and answers whoever sent the last datagram (PX4
SITL's companion layout: PX4 sends to 14540+i from 14580+i). ``udpout://HOST:PORT`` sends
to HOST:PORT from an ephemeral port. ``serial:///dev/ttyX?baud=921600`` opens a serial
port raw (termios), the way a companion computer talks to a flight controller.
"""

from __future__ import annotations

import asyncio
import os
import socket
import termios
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from urllib.parse import parse_qs, urlparse


class LinkUrlError(ValueError):
    pass


@dataclass(frozen=True)
class LinkUrl:
    scheme: str  # udpin, udpout, serial
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 921600

    @classmethod
    def parse(cls, text: str) -> LinkUrl:
        u = urlparse(text)
        if u.scheme in ("udpin", "udpout"):
            if not u.hostname or not u.port:
                raise LinkUrlError(f"{text!r}: expected {u.scheme}://HOST:PORT")
            return cls(u.scheme, u.hostname, u.port)
        if u.scheme == "serial":
            dev = u.path or u.netloc
            if not dev:
                raise LinkUrlError(f"{text!r}: expected serial:///dev/ttyX:921600 or serial:///dev/ttyX?baud=921600")
            q = parse_qs(u.query)
            baud_text = q.get("baud", [""])[0]
            # serial:///dev/ttyAMA0:921600 (the form the example configs use): a trailing :digits is the baud
            head, sep, tail = dev.rpartition(":")
            if sep and tail.isdigit() and head:
                if baud_text and baud_text != tail:
                    raise LinkUrlError(f"{text!r}: two baud rates ({tail} and ?baud={baud_text})")
                dev, baud_text = head, tail
            try:
                baud = int(baud_text or "921600")
            except ValueError as e:
                raise LinkUrlError(f"{text!r}: baud must be an integer") from e
            if not hasattr(termios, f"B{baud}"):
                raise LinkUrlError(f"{text!r}: unsupported baud rate {baud}")
            return cls("serial", device=dev, baud=baud)
        raise LinkUrlError(f"{text!r}: unknown link scheme (use udpin://, udpout:// or serial://)")


class _Udp:
    """A non-blocking UDP socket, read on readiness until it is empty. Not asyncio's datagram transport: that
    reads one datagram per loop iteration, so a backlog (a stalled daemon on a loaded host) drained over
    several ticks, each of which flew on an old sample stamped as just received."""

    MAX_PER_WAKE = 1024  # a flood cannot hold the loop: the rest waits for the next readiness

    def __init__(self, on_bytes: Callable[[bytes, float], None], sock: socket.socket, fixed_peer, *,
                 learn_peer: bool) -> None:
        self.on_bytes = on_bytes
        self.sock = sock
        self.peer = fixed_peer
        self.learn_peer = learn_peer
        self.send_errors = 0

    def readable(self) -> None:
        for _ in range(self.MAX_PER_WAKE):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # ICMP port unreachable on a connected socket while PX4 is not up yet
                self.send_errors += 1
                return
            if self.learn_peer:
                self.peer = addr
            self.on_bytes(data, time.monotonic())

    def send(self, data: bytes) -> bool:
        if self.peer is None:
            return False  # udpin before the vehicle's first datagram: nobody to answer yet
        try:
            if self.learn_peer:
                self.sock.sendto(data, self.peer)
            else:
                self.sock.send(data)  # udpout: connected
            return True
        except (BlockingIOError, InterruptedError):
            return False
        except OSError:
            self.send_errors += 1
            return False


class MavTransport:
    """Send bytes to the vehicle; received bytes go to ``on_bytes(data, now_s)``."""

    def __init__(self, url: LinkUrl) -> None:
        self.url = url
        self._udp: _Udp | None = None
        self._fd: int | None = None
        self._readable: Callable[[], None] | None = None  # reads the link until empty (UDP or serial)
        self.stream = url.scheme == "serial"

    async def open(self, on_bytes: Callable[[bytes, float], None]) -> None:
        loop = asyncio.get_running_loop()
        u = self.url
        if u.scheme in ("udpin", "udpout"):
            family = socket.getaddrinfo(u.host, u.port, type=socket.SOCK_DGRAM)[0][0]
            sock = socket.socket(family, socket.SOCK_DGRAM)
            sock.setblocking(False)
            try:
                if u.scheme == "udpin":
                    sock.bind((u.host, u.port))
                    udp = _Udp(on_bytes, sock, None, learn_peer=True)
                else:
                    sock.connect((u.host, u.port))
                    udp = _Udp(on_bytes, sock, sock.getpeername(), learn_peer=False)
            except OSError:
                sock.close()
                raise
            self._udp, self._readable = udp, udp.readable
            loop.add_reader(sock.fileno(), udp.readable)
        else:
            fd = os.open(u.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{u.baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            self._fd = fd

            def readable() -> None:
                for _ in range(_Udp.MAX_PER_WAKE):  # as UDP: drained, so a tick never flies on a backlog's old state
                    try:
                        data = os.read(fd, 4096)
                    except BlockingIOError:
                        return
                    if not data:
                        return
                    on_bytes(data, time.monotonic())

            self._readable = readable
            loop.add_reader(fd, readable)

    def poll(self) -> None:
        """Read whatever has arrived, now (before a tick: its state is the newest the vehicle sent)."""
        if self._readable is not None:
            self._readable()

    def send(self, data: bytes) -> bool:
        if self._udp is not None:
            return self._udp.send(data)
        if self._fd is not None:
            try:
                os.write(self._fd, data)
                return True
            except BlockingIOError:
                return False
        return False

    def close(self) -> None:
        self._readable = None
        if self._udp is not None:
            try:
                asyncio.get_event_loop().remove_reader(self._udp.sock.fileno())
            except (RuntimeError, ValueError):  # no loop any more, or the socket is closed already
                pass
            self._udp.sock.close()
            self._udp = None
        if self._fd is not None:
            asyncio.get_event_loop().remove_reader(self._fd)
            os.close(self._fd)
            self._fd = None
