"""MAVLink endpoints for the firmware's serial ports, from pymavlink-style URLs.

`open_endpoint(url)` gives a non-blocking byte port (the HAL's `SerialPort`:
`read() -> bytes`, `write(data) -> int`) plus `close()` and `url`:

- ``tcp:HOST:PORT`` / ``tcpin:HOST:PORT`` -- a TCP server like ArduPilot's
  SERIAL0 in SITL, but with any number of clients at once; reconnects welcome.
  Every client gets every write; a dead client is dropped silently, and a
  client that stops reading loses output once `CLIENT_BACKLOG_BYTES` are
  queued for it, without slowing the others.
- ``udpout:HOST:PORT`` -- sends datagrams to HOST:PORT, reads the replies.
- ``udpin:HOST:PORT`` (or ``udp:``) -- listens; it cannot send until a peer
  has spoken, then sends to the last peer heard.
- ``pty[:LINK][,BAUD]`` -- a serial port on a new pseudo-terminal, paced at
  BAUD (`sitl.serial_endpoint`).

HOST defaults to 127.0.0.1 (``tcp:5760`` or ``tcp::5760``). Port 0 on a
listening endpoint picks a free port, and `url` shows the real one.

Input from several sources (TCP clients, UDP peers) is reassembled per source
so that `read()` returns whole MAVLink frames, never two clients' halves
interleaved; bytes outside frames pass through for the parser to count.
No threads: everything happens inside `read()` and `write()`.
"""

from __future__ import annotations

import socket
from typing import Protocol

from hytaq_fw.gcs.channel import frame_length, next_marker

CLIENT_BACKLOG_BYTES = 64 * 1024
READ_CHUNK_BYTES = 65536
MAX_READ_PER_SOURCE_BYTES = 256 * 1024
DEFAULT_HOST = "127.0.0.1"


class Endpoint(Protocol):
    """A non-blocking MAVLink byte port."""

    url: str

    def read(self) -> bytes:
        """Whole frames (and stray bytes) received since the last call."""

    def write(self, data: bytes) -> int:
        """Send `data` (whole frames); returns len(data), or 0 if nobody took it."""

    def close(self) -> None:
        """Release the sockets."""


class FrameReassembler:
    """Holds back a source's incomplete trailing frame until it is complete."""

    __slots__ = ("_buf",)

    def __init__(self) -> None:
        self._buf = bytearray()

    @property
    def idle(self) -> bool:
        return not self._buf

    def feed(self, data: bytes) -> bytes:
        """The longest prefix of everything received that ends on a frame boundary."""
        buf = self._buf
        buf += data
        n = len(buf)
        i = 0
        while i < n:
            b = buf[i]
            if b != 0xFE and b != 0xFD:
                i = next_marker(buf, i)
                continue
            length = frame_length(buf, i)
            if length == 0 or n - i < length:
                break
            i += length
        out = bytes(buf[:i])
        del buf[:i]
        return out


def _parse_host_port(rest: str, url: str) -> tuple[str, int]:
    host, sep, port_text = rest.rpartition(":")
    if not sep:
        host, port_text = "", rest
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{url!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{url!r}: port {port} out of range 0..65535")
    return host or DEFAULT_HOST, port


def open_endpoint(url: str) -> Endpoint:
    """Open the endpoint for a pymavlink-style URL; ValueError for a bad URL.

    Socket errors (address in use, unknown host) propagate as OSError.
    """
    if url == "pty" or url.startswith(("pty:", "pty,")):
        from sitl.serial_endpoint import PtyEndpoint  # it builds on this module

        return PtyEndpoint(url)
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise ValueError(f"{url!r}: expected SCHEME:HOST:PORT (tcp, tcpin, udpin, udpout)")
    host, port = _parse_host_port(rest, url)
    if scheme in ("tcp", "tcpin"):
        return TcpServerEndpoint(scheme, host, port)
    if scheme in ("udpin", "udp"):
        return UdpInEndpoint(scheme, host, port)
    if scheme == "udpout":
        if port == 0:
            raise ValueError(f"{url!r}: udpout needs the destination port")
        return UdpOutEndpoint(host, port)
    raise ValueError(f"{url!r}: unknown scheme {scheme!r} (tcp, tcpin, udpin, udpout)")


class _TcpClient:
    __slots__ = ("sock", "framer", "backlog")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.framer = FrameReassembler()
        self.backlog = bytearray()

    def drain(self) -> bool:
        """Send what the socket takes now; False if the client is gone."""
        backlog = self.backlog
        while backlog:
            try:
                sent = self.sock.send(backlog)
            except (BlockingIOError, InterruptedError):
                return True
            except OSError:
                return False
            del backlog[:sent]
        return True


class TcpServerEndpoint:
    """TCP server endpoint; several clients at once."""

    def __init__(self, scheme: str, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(8)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._clients: list[_TcpClient] = []
        self.url = f"{scheme}:{host}:{sock.getsockname()[1]}"

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def _accept(self) -> None:
        while True:
            try:
                conn, _ = self._sock.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(_TcpClient(conn))

    def _drop(self, client: _TcpClient) -> None:
        self._clients.remove(client)
        client.sock.close()

    def read(self) -> bytes:
        self._accept()
        out = bytearray()
        for client in list(self._clients):
            taken = 0
            while taken < MAX_READ_PER_SOURCE_BYTES:
                try:
                    data = client.sock.recv(READ_CHUNK_BYTES)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    self._drop(client)
                    break
                if not data:
                    self._drop(client)
                    break
                taken += len(data)
                out += client.framer.feed(data)
        return bytes(out)

    def write(self, data: bytes) -> int:
        self._accept()
        accepted = False
        for client in list(self._clients):
            if len(client.backlog) + len(data) > CLIENT_BACKLOG_BYTES:
                if not client.drain():
                    self._drop(client)
                continue
            client.backlog += data
            if client.drain():
                accepted = True
            else:
                self._drop(client)
        return len(data) if accepted else 0

    def close(self) -> None:
        for client in self._clients:
            client.sock.close()
        self._clients.clear()
        self._sock.close()


class _UdpEndpoint:
    """Shared datagram handling: per-peer reassembly, the peer to send to."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        self._sock = sock
        self._peer = peer
        self._framers: dict[tuple[str, int], FrameReassembler] = {}

    def _heard(self, addr: tuple[str, int]) -> None:
        """A datagram came from `addr`."""

    def read(self) -> bytes:
        out = bytearray()
        taken = 0
        while taken < MAX_READ_PER_SOURCE_BYTES:
            try:
                data, addr = self._sock.recvfrom(READ_CHUNK_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # An ICMP error reported on the socket: nothing to read.
                break
            taken += len(data)
            self._heard(addr)
            framer = self._framers.get(addr)
            if framer is None:
                framer = self._framers[addr] = FrameReassembler()
            out += framer.feed(data)
            if framer.idle:
                del self._framers[addr]
        return bytes(out)

    def write(self, data: bytes) -> int:
        if self._peer is None or not data:
            return 0
        try:
            self._sock.sendto(data, self._peer)
        except OSError:
            return 0
        return len(data)

    def close(self) -> None:
        self._sock.close()


class UdpOutEndpoint(_UdpEndpoint):
    """Sends to a fixed address (a ground station listening with udpin)."""

    def __init__(self, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            target = (socket.gethostbyname(host), port)
            local = DEFAULT_HOST if target[0].startswith("127.") else ""
            sock.bind((local, 0))
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        super().__init__(sock, target)
        self.url = f"udpout:{host}:{port}"


class UdpInEndpoint(_UdpEndpoint):
    """Listens; replies to the last peer heard from."""

    def __init__(self, scheme: str, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        super().__init__(sock, None)
        self.url = f"{scheme}:{host}:{sock.getsockname()[1]}"

    @property
    def peer(self) -> tuple[str, int] | None:
        """The address writes go to (None until a peer has spoken)."""
        return self._peer

    def _heard(self, addr: tuple[str, int]) -> None:
        self._peer = addr
