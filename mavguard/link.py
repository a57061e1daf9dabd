"""MAVLink links: connection strings, non-blocking sockets and serial ports, re-opening.

Connection strings as pymavlink and MAVProxy write them:

- ``udpin:HOST:PORT`` (or ``udp:``) listen; send to every peer heard from;
- ``udpout:HOST:PORT`` send there, hear its replies;
- ``tcp:HOST:PORT`` connect (re-connect when dropped); ``tcpin:HOST:PORT`` accept one client;
- ``DEVICE[,BAUD]`` or ``serial:DEVICE[:BAUD]`` a serial port (``/dev/ttyACM0,921600``).

A ``Link`` moves bytes only; the daemon owns the pymavlink codec. A link that fails while running
is closed and re-opened with a growing delay; a link that cannot be opened at start is a
``LinkError`` (the CLI exits with its message).
"""

from __future__ import annotations

import errno
import socket
from dataclasses import dataclass

from .errors import LinkError

KINDS = ("udpin", "udpout", "tcp", "tcpin", "serial")
UDP_MAX = 65535


@dataclass(frozen=True)
class Endpoint:
    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0
    text: str = ""


def _host_port(conn: str, rest: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise LinkError(conn, "expected HOST:PORT after the scheme, e.g. udpin:0.0.0.0:14550")
    try:
        value = int(port)
    except ValueError:
        raise LinkError(conn, f"port {port!r} is not a number") from None
    if not 0 <= value <= 65535:
        raise LinkError(conn, f"port {value} is outside 0..65535")
    return host, value


def parse_connection(conn: str, default_baud: int = 115200) -> Endpoint:
    """Parse a connection string; ``LinkError`` says what is wrong with it."""
    if not isinstance(conn, str) or not conn.strip():
        raise LinkError(str(conn), "empty connection string")
    conn = conn.strip()
    scheme, sep, rest = conn.partition(":")
    if sep and scheme in ("udp", "udpin", "udpout", "tcp", "tcpin"):
        host, port = _host_port(conn, rest)
        kind = "udpin" if scheme == "udp" else scheme
        if kind in ("udpout", "tcp") and port == 0:
            raise LinkError(conn, "a destination port of 0 cannot be reached")
        return Endpoint(kind, host, port, text=conn)
    if scheme == "serial" and sep:
        device, _, baud = rest.rpartition(":")
        if not baud.isdigit():
            device, baud = rest, ""
        return _serial(conn, device, baud, default_baud)
    if sep and scheme.isalpha() and len(scheme) > 1:
        raise LinkError(conn, f"unknown scheme {scheme!r}: use udpin:, udpout:, udp:, tcp:, tcpin:, serial: or a device path")
    device, _, baud = conn.partition(",")
    if not (device.startswith("/") or device.upper().startswith("COM")):
        raise LinkError(conn, "not a connection string: use udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                              "tcpin:HOST:PORT or a serial device like /dev/ttyACM0,921600")
    return _serial(conn, device, baud, default_baud)


def _serial(conn, device, baud, default_baud) -> Endpoint:
    if not device:
        raise LinkError(conn, "no serial device given")
    if baud:
        try:
            rate = int(baud)
        except ValueError:
            raise LinkError(conn, f"baud rate {baud!r} is not a number") from None
        if rate <= 0:
            raise LinkError(conn, f"baud rate {rate} must be positive")
    else:
        rate = default_baud
    return Endpoint("serial", device=device, baud=rate, text=conn)


class Link:
    """One endpoint. ``open`` / ``fileno`` / ``read`` / ``write`` / ``close``; never blocks."""

    def __init__(self, name: str, endpoint: Endpoint):
        self.name = name
        self.endpoint = endpoint
        self._sock = None
        self._listen = None
        self._serial = None
        self._peers: dict = {}
        self.is_open = False
        self.opens = 0
        self.failures = 0

    # ------------------------------------------------------------------ life cycle
    def open(self) -> None:
        ep = self.endpoint
        try:
            if ep.kind == "udpin":
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((ep.host, ep.port))
                self._sock = s
            elif ep.kind == "udpout":
                s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                s.bind(("0.0.0.0", 0))
                self._peers = {(socket.gethostbyname(ep.host), ep.port): True}
                self._sock = s
            elif ep.kind == "tcp":
                s = socket.create_connection((ep.host, ep.port), timeout=1.0)
                s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self._sock = s
            elif ep.kind == "tcpin":
                s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind((ep.host, ep.port))
                s.listen(1)
                s.setblocking(False)
                self._listen = s
            else:
                import serial  # pyserial: only needed for a serial link

                try:
                    self._serial = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=0)
                except serial.SerialException as exc:
                    raise OSError(errno.ENODEV, str(exc)) from None
        except OSError as exc:
            self.close()
            raise LinkError(ep.text, f"cannot open {self.name} link: {exc.strerror or exc}") from None
        if self._sock is not None:
            self._sock.setblocking(False)
        self.is_open = True
        self.opens += 1

    def close(self) -> None:
        for attr in ("_sock", "_listen", "_serial"):
            obj = getattr(self, attr)
            if obj is not None:
                try:
                    obj.close()
                except OSError:
                    pass
                setattr(self, attr, None)
        self.is_open = False

    def fail(self) -> None:
        """Mark the link broken (the daemon re-opens it later)."""
        self.failures += 1
        self.close()

    @property
    def local_port(self) -> int:
        s = self._sock or self._listen
        return s.getsockname()[1] if s is not None else 0

    def fileno(self) -> int:
        if self._serial is not None:
            return self._serial.fileno()
        s = self._sock if self._sock is not None else self._listen
        if s is None:
            raise OSError(errno.EBADF, "link is closed")
        return s.fileno()

    # ------------------------------------------------------------------ bytes
    def read(self) -> list[bytes]:
        """Everything waiting now (a list of datagrams or stream chunks); ``OSError`` if broken."""
        ep = self.endpoint
        out = []
        if ep.kind == "tcpin" and self._sock is None:
            try:
                conn, _ = self._listen.accept()
            except BlockingIOError:
                return out
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock = conn
            return out
        if self._serial is not None:
            data = self._serial.read(self._serial.in_waiting or 1)
            return [data] if data else out
        for _ in range(256):
            try:
                if ep.kind in ("udpin", "udpout"):
                    data, addr = self._sock.recvfrom(UDP_MAX)
                    if ep.kind == "udpin":
                        self._peers[addr] = True
                else:
                    data = self._sock.recv(UDP_MAX)
                    if not data:
                        if ep.kind == "tcpin":  # the client left: wait for the next one
                            self._sock.close()
                            self._sock = None
                            return out
                        raise OSError(errno.ECONNRESET, "connection closed by peer")
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                if ep.kind in ("udpin", "udpout"):  # ICMP port unreachable: the peer is not up yet
                    continue
                raise
            out.append(data)
        return out

    def write(self, buf: bytes) -> None:
        ep = self.endpoint
        try:
            if ep.kind in ("udpin", "udpout"):
                for addr in list(self._peers):
                    try:
                        self._sock.sendto(buf, addr)
                    except ConnectionRefusedError:
                        pass
            elif ep.kind in ("tcp", "tcpin"):
                if self._sock is not None:
                    self._sock.send(buf)
            elif self._serial is not None:
                self._serial.write(buf)
        except (BlockingIOError, InterruptedError):
            pass  # a full buffer drops the packet, as a radio would; never block the loop
        except OSError:
            if ep.kind in ("udpin", "udpout"):
                return
            raise

    def kernel_drops(self) -> int | None:
        """Datagrams the kernel dropped for this UDP socket (its receive queue was full), from
        ``/proc/net/udp``; ``None`` for other links or where that file is not there."""
        if self.endpoint.kind not in ("udpin", "udpout") or self._sock is None:
            return None
        port = f":{self._sock.getsockname()[1]:04X}"
        try:
            with open("/proc/net/udp") as fh:
                for line in fh.readlines()[1:]:
                    cols = line.split()
                    if cols[1].endswith(port):
                        return int(cols[-1])
        except (OSError, ValueError, IndexError):
            return None
        return None

    @property
    def has_peer(self) -> bool:
        if self.endpoint.kind in ("udpin", "udpout"):
            return bool(self._peers)
        return self._sock is not None or self._serial is not None


def describe(endpoint: Endpoint) -> str:
    if endpoint.kind == "serial":
        return f"serial {endpoint.device} at {endpoint.baud} baud"
    return f"{endpoint.kind} {endpoint.host}:{endpoint.port}"

