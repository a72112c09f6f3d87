"""Byte transports behind pymavlink-style connection strings.

Own sockets rather than ``mavutil`` connections so that every failure surfaces as an
exception the :class:`~navfuse.mavlink.link.Link` can count and retry: a UDP socket
is ``connect()``-ed so that an absent receiver on loopback comes back as
``ECONNREFUSED``; TCP and serial report closed peers and unplugged ports directly.
All reads are non-blocking.
"""

from __future__ import annotations

import errno
import ipaddress
import os
import select
import socket
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Literal

Kind = Literal["udpout", "udpin", "tcp", "tcpin", "serial"]


class NoPeer(OSError):
    """A listening transport has nobody to send to yet."""


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string."""

    kind: Kind
    host: str | None = None
    port: int | None = None
    device: str | None = None
    baud: int = 57600

    @property
    def is_loopback(self) -> bool:
        if self.host is None:
            return True
        if self.host == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_url(url: str) -> Endpoint:
    """Parse ``udpout:H:P``, ``udpin:H:P``, ``tcp:H:P``, ``tcpin:H:P``, ``serial:DEV:BAUD`` or ``DEV,BAUD``."""
    text = url.strip()
    for prefix in ("udpout", "udpin", "tcpin", "tcp"):
        if text.startswith(prefix + ":"):
            host, sep, port = text[len(prefix) + 1 :].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
                raise ValueError(f"connection string {url!r}: expected {prefix}:HOST:PORT with PORT in 1..65535")
            return Endpoint(prefix, host=host, port=int(port))  # type: ignore[arg-type]
    if text.startswith("serial:"):
        device, sep, baud = text[len("serial:") :].rpartition(":")
        if not sep or not baud.isdigit():
            raise ValueError(f"connection string {url!r}: expected serial:DEVICE:BAUD")
        return Endpoint("serial", device=device, baud=int(baud))
    if text.startswith("/dev/") or text.upper().startswith("COM"):
        device, _, baud = text.partition(",")
        if baud and not baud.isdigit():
            raise ValueError(f"connection string {url!r}: baud {baud!r} is not a number")
        return Endpoint("serial", device=device, baud=int(baud) if baud else 57600)
    raise ValueError(
        f"connection string {url!r} not understood; expected udpout:HOST:PORT, udpin:HOST:PORT, "
        "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device like /dev/ttyUSB0,57600"
    )


class Transport(ABC):
    """Opens, writes whole MAVLink packets, reads what is waiting, closes."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint

    @abstractmethod
    def open(self) -> None: ...

    @abstractmethod
    def write(self, data: bytes) -> None: ...

    #: Whether reads return whole datagrams (UDP), so a packet never spans two reads.
    datagrams = False

    @abstractmethod
    def read(self) -> bytes: ...

    def read_chunks(self) -> list[bytes]:
        """What is waiting, one chunk per datagram for UDP (one chunk otherwise)."""
        data = self.read()
        return [data] if data else []

    @abstractmethod
    def close(self) -> None: ...


def _drain(sock: socket.socket) -> bytes:
    chunks = []
    while True:
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            break
        if not data:
            raise ConnectionResetError("peer closed the connection")
        chunks.append(data)
    return b"".join(chunks)


class UdpOut(Transport):
    def open(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.connect((self.endpoint.host, self.endpoint.port))

    datagrams = True

    def write(self, data: bytes) -> None:
        self.sock.send(data)

    def read(self) -> bytes:
        return b"".join(self.read_chunks())

    def read_chunks(self) -> list[bytes]:
        chunks = []
        while True:
            try:
                chunks.append(self.sock.recv(65536))
            except (BlockingIOError, InterruptedError):
                return chunks

    def close(self) -> None:
        self.sock.close()


class UdpIn(Transport):
    """Listens on HOST:PORT; sends to whoever sent last (as pymavlink's ``udpin``)."""

    peer: tuple[str, int] | None = None
    datagrams = True

    def open(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setblocking(False)
        self.sock.bind((self.endpoint.host, self.endpoint.port))

    def write(self, data: bytes) -> None:
        if self.peer is None:
            self.read()
        if self.peer is None:
            raise NoPeer(f"udpin:{self.endpoint.host}:{self.endpoint.port} has not heard from a peer yet")
        self.sock.sendto(data, self.peer)

    def read(self) -> bytes:
        return b"".join(self.read_chunks())

    def read_chunks(self) -> list[bytes]:
        chunks = []
        while True:
            try:
                data, self.peer = self.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return chunks
            except ConnectionRefusedError:  # ICMP from a peer that went away
                continue
            chunks.append(data)

    def close(self) -> None:
        self.sock.close()


class TcpClient(Transport):
    """TCP client that never blocks: the connect completes in the background, and
    packets wait in a bounded buffer while the socket cannot take them."""

    def __init__(self, endpoint: Endpoint, max_pending_bytes: int = 65536, connect_timeout_s: float = 3.0) -> None:
        super().__init__(endpoint)
        self.max_pending_bytes = max_pending_bytes
        self.connect_timeout_s = connect_timeout_s
        self.pending = bytearray()
        self.connected = False

    def open(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.pending.clear()
        self.connected = False
        err = self.sock.connect_ex((self.endpoint.host, self.endpoint.port))
        if err not in (0, errno.EINPROGRESS, errno.EWOULDBLOCK):
            self.sock.close()
            raise OSError(err, os.strerror(err))
        self.connected = err == 0
        self._connect_started = time.monotonic()

    def _check_connected(self) -> bool:
        if not self.connected:
            _, writable, _ = select.select([], [self.sock], [], 0)
            if not writable:
                if time.monotonic() - self._connect_started > self.connect_timeout_s:
                    raise TimeoutError(f"tcp:{self.endpoint.host}:{self.endpoint.port}: connect timed out")
                return False
            err = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR)
            if err:
                raise OSError(err, os.strerror(err))
            self.connected = True
        return True

    def write(self, data: bytes) -> None:
        if len(self.pending) + len(data) > self.max_pending_bytes:
            raise NoPeer(f"tcp:{self.endpoint.host}:{self.endpoint.port} is not taking data (buffer full)")
        self.pending.extend(data)
        if not self._check_connected():
            return
        while self.pending:
            try:
                sent = self.sock.send(self.pending)
            except (BlockingIOError, InterruptedError):
                return
            del self.pending[:sent]

    def read(self) -> bytes:
        if not self._check_connected():
            return b""
        return _drain(self.sock)

    def close(self) -> None:
        self.sock.close()


class TcpServer(Transport):
    """Listens on HOST:PORT and talks to the latest client."""

    client: socket.socket | None = None

    def open(self) -> None:
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.listener.bind((self.endpoint.host, self.endpoint.port))
        self.listener.listen(1)
        self.listener.setblocking(False)

    def _accept(self) -> None:
        try:
            client, _ = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.client is not None:
            self.client.close()
        client.settimeout(0.5)
        self.client = client

    def write(self, data: bytes) -> None:
        self._accept()
        if self.client is None:
            raise NoPeer(f"tcpin:{self.endpoint.host}:{self.endpoint.port} has no client yet")
        try:
            self.client.sendall(data)
        except OSError:
            self.client.close()
            self.client = None
            raise

    def read(self) -> bytes:
        self._accept()
        if self.client is None:
            return b""
        self.client.setblocking(False)
        try:
            return _drain(self.client)
        except OSError:
            self.client.close()
            self.client = None
            raise
        finally:
            if self.client is not None:
                self.client.settimeout(0.5)

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.listener.close()


class Serial(Transport):
    def open(self) -> None:
        import serial  # pyserial

        self.port = serial.Serial(self.endpoint.device, self.endpoint.baud, timeout=0, write_timeout=0.5)

    def write(self, data: bytes) -> None:
        self.port.write(data)

    def read(self) -> bytes:
        waiting = self.port.in_waiting
        return self.port.read(waiting) if waiting else b""

    def close(self) -> None:
        self.port.close()


def make_transport(endpoint: Endpoint) -> Transport:
    return {"udpout": UdpOut, "udpin": UdpIn, "tcp": TcpClient, "tcpin": TcpServer, "serial": Serial}[endpoint.kind](endpoint)
