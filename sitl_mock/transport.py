"""Sockets for the vehicle's link, named by pymavlink-style connection strings.

- ``udpin:HOST:PORT`` (also ``udp:`` or a bare ``HOST:PORT``): listen; send to every peer
  that has talked to us (up to 16, oldest dropped first). Port 0 picks a free port.
- ``udpout:HOST:PORT``: send to that address, and also to anyone else who talks to us.
- ``tcpin:HOST:PORT``: listen for one TCP client at a time (a new one replaces a gone one).
- ``tcp:HOST:PORT``: connect to a TCP server; reconnect every second while it is away.

Send errors (nobody listening yet, a peer gone) are counted in ``send_errors``, never fatal.
"""

from __future__ import annotations

import errno
import socket
import time
from dataclasses import dataclass

from sitl_mock.errors import ConnectionStringError

KINDS = ("udpin", "udpout", "tcpin", "tcp")
_MAX_UDP_PEERS = 16
Peer = tuple[str, int]


@dataclass(frozen=True)
class Endpoint:
    kind: str
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str) -> Endpoint:
    """``udpin:0.0.0.0:14550`` -> Endpoint; raises ConnectionStringError saying what is allowed."""
    allowed = "use udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT or tcp:HOST:PORT"
    parts = text.split(":")
    if len(parts) == 2:
        parts = ["udpin"] + parts
    if len(parts) != 3:
        if text.startswith("/dev/") or text.upper().startswith("COM"):
            raise ConnectionStringError(text, "serial devices are not supported; " + allowed)
        raise ConnectionStringError(text, allowed)
    kind, host, port_text = parts
    kind = {"udp": "udpin"}.get(kind, kind)
    if kind not in KINDS:
        raise ConnectionStringError(text, f"unknown kind {kind!r}; " + allowed)
    if not host:
        raise ConnectionStringError(text, "the host is empty; " + allowed)
    try:
        port = int(port_text)
    except ValueError:
        raise ConnectionStringError(text, f"port {port_text!r} is not a number") from None
    lowest = 0 if kind in ("udpin", "tcpin") else 1
    if not lowest <= port <= 65535:
        raise ConnectionStringError(text, f"port must be in [{lowest}, 65535], got {port}")
    return Endpoint(kind, host, port)


class Link:
    """A bidirectional byte link; ``recv`` never blocks."""

    send_errors = 0

    def sockets(self) -> list[socket.socket]:
        raise NotImplementedError

    def recv(self) -> list[tuple[object, bytes]]:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        """Send ``data`` to every peer; False if it reached none (no peer known yet, or an error)."""
        raise NotImplementedError

    def close(self) -> None:
        for sock in self.sockets():
            sock.close()

    def describe(self) -> str:
        raise NotImplementedError


class UdpLink(Link):
    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.peers: list[Peer] = []
        self.send_errors = 0
        if endpoint.kind == "udpin":
            self.sock.bind((endpoint.host, endpoint.port))
        else:
            self.peers.append((socket.gethostbyname(endpoint.host), endpoint.port))
            self.sock.bind(("0.0.0.0", 0))

    def sockets(self) -> list[socket.socket]:
        return [self.sock]

    def recv(self) -> list[tuple[object, bytes]]:
        out: list[tuple[object, bytes]] = []
        while True:
            try:
                data, peer = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:  # ICMP port unreachable from an earlier send: not ours to fail on
                continue
            if peer not in self.peers:
                self.peers.append(peer)
                if len(self.peers) > _MAX_UDP_PEERS:
                    self.peers.pop(1 if self.endpoint.kind == "udpout" else 0)
            out.append((peer, data))

    def send(self, data: bytes) -> bool:
        sent = False
        for peer in self.peers:
            try:
                self.sock.sendto(data, peer)
                sent = True
            except OSError:
                self.send_errors += 1
        return sent

    def describe(self) -> str:
        host, port = self.sock.getsockname()[:2]
        if self.endpoint.kind == "udpin":
            return f"udpin:{host}:{port}"
        return f"udpout:{self.endpoint.host}:{self.endpoint.port} (from {host}:{port})"


class TcpLink(Link):
    """``tcpin`` (listen, one client) or ``tcp`` (connect, reconnect while the server is away)."""

    def __init__(self, endpoint: Endpoint) -> None:
        self.endpoint = endpoint
        self.listener: socket.socket | None = None
        self.client: socket.socket | None = None
        self.send_errors = 0
        self._next_attempt = 0.0
        if endpoint.kind == "tcpin":
            self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((endpoint.host, endpoint.port))
            self.listener.listen(1)
            self.listener.setblocking(False)
        else:
            self._connect()

    def _connect(self) -> None:
        self._next_attempt = time.monotonic() + 1.0
        sock = socket.create_connection((self.endpoint.host, self.endpoint.port), timeout=0.5)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.setblocking(False)
        self.client = sock

    def sockets(self) -> list[socket.socket]:
        return [s for s in (self.listener, self.client) if s is not None]

    def _drop_client(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    def recv(self) -> list[tuple[object, bytes]]:
        if self.listener is not None:
            try:
                sock, _ = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                pass
            else:
                self._drop_client()
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                sock.setblocking(False)
                self.client = sock
        elif self.client is None and time.monotonic() >= self._next_attempt:
            try:
                self._connect()
            except OSError:
                pass
        out: list[tuple[object, bytes]] = []
        while self.client is not None:
            try:
                data = self.client.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop_client()
                break
            if not data:
                self._drop_client()
                break
            out.append((self.endpoint, data))
        return out

    def send(self, data: bytes) -> bool:
        if self.client is None:
            return False
        try:
            self.client.sendall(data)
            return True
        except BlockingIOError:
            self.send_errors += 1  # the peer is not reading: drop rather than stall the clock
        except OSError as exc:
            self.send_errors += 1
            if exc.errno != errno.EAGAIN:
                self._drop_client()
        return False

    def describe(self) -> str:
        if self.listener is not None:
            host, port = self.listener.getsockname()[:2]
            return f"tcpin:{host}:{port}"
        return f"tcp:{self.endpoint.host}:{self.endpoint.port}"


def open_link(endpoint: Endpoint) -> Link:
    """Open the sockets; OSError (address in use, cannot connect) propagates to the CLI."""
    if endpoint.kind in ("udpin", "udpout"):
        return UdpLink(endpoint)
    return TcpLink(endpoint)
