"""MAVLink endpoints for the firmware's serial ports, from pymavlink-style URLs.

`open_endpoint(url)` gives a non-blocking byte port (the HAL's `SerialPort`:
`read() -> bytes`, `write(data) -> int`) plus `close()` and `url`:

- ``tcp:HOST:PORT`` / ``tcpin:HOST:PORT`` -- a TCP server like ArduPilot's
  SERIAL0 in SITL, but with up to `MAX_TCP_CLIENTS` clients at once;
  reconnects welcome. A connection beyond that is accepted and closed at
  once and counted in `refused_clients` (the simulation reports it by
  STATUSTEXT), so that the process always has file descriptors left for its
  parameter store and log. Every client gets every write; a dead client is
  dropped silently, and a client that stops reading loses output once
  `CLIENT_BACKLOG_BYTES` are queued for it, without slowing the others. A
  client that half-closes (shuts down its sending side) keeps receiving
  until it closes fully or a write to it fails.
- ``udpout:HOST:PORT`` -- sends datagrams to HOST:PORT, reads the replies.
- ``udpin:HOST:PORT`` (or ``udp:``) -- listens; it cannot send until a peer
  has sent a valid MAVLink message, then sends to the last source of one
  (pymavlink's rule, but bytes that are not a checksum-valid message never
  move the channel: ArduPilot goes further and keeps the first sender).
- ``pty[:LINK][,BAUD]`` -- a serial port on a new pseudo-terminal, paced at
  BAUD (`sitl.serial_endpoint`).

HOST defaults to 127.0.0.1 (``tcp:5760`` or ``tcp::5760``). Port 0 on a
listening endpoint picks a free port, and `url` shows the real one.

Each `read()` takes at most `READ_BUDGET_BYTES` from the sockets (shared
fairly among TCP clients; for UDP, plus the datagram that crosses it); the
rest waits in the kernel for the next call, so a flood costs the vehicle a
bounded amount of work per ground-station update. Input is reassembled per
source (TCP client, or UDP address: the last `MAX_UDP_SOURCES`) so that
`read()` returns whole MAVLink frames, never two sources' halves
interleaved, and one source's incomplete frame never holds up another's;
bytes outside frames pass through for the parser to count. No threads:
everything happens inside `read()` and `write()`.
"""

from __future__ import annotations

import socket
from typing import Protocol, runtime_checkable

from hytaq_fw.mavlink_framing import (
    STX_V1,
    STX_V2,
    checksum_ok,
    first_message,
    frame_length,
    header_length,
    header_problem,
    next_marker,
)

CLIENT_BACKLOG_BYTES = 64 * 1024
#: The most one `read()` takes from the sockets (plus, for UDP, the last
#: datagram that crossed it); at 50 ground-station updates per second a
#: channel takes in up to 200 kB/s.
READ_BUDGET_BYTES = 4096
#: TCP clients served at once (ArduPilot's SITL serves one per port). With
#: this cap the endpoints of a process hold a few dozen descriptors at most,
#: far inside the usual limit of 1024.
MAX_TCP_CLIENTS = 8
#: UDP sources whose incomplete trailing frame is kept for reassembly.
MAX_UDP_SOURCES = 16
#: The most one UDP datagram carries: within a network packet, as MAVLink
#: senders keep them (MAVSDK reads datagrams into 2 kB and drops the rest).
DATAGRAM_BYTES = 1400
DEFAULT_HOST = "127.0.0.1"
_LISTEN_BACKLOG = 8


@runtime_checkable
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
    """Holds back a source's incomplete trailing frame until it is complete.

    Only what can begin a message is held back (a header still arriving, or
    a plausible header whose frame is, with no whole message inside it yet):
    bytes that cannot, such as a flood's last 0xFE, pass on at once rather
    than hold up the frames behind them. A complete frame is passed on as
    one piece only if its checksum holds: a damaged one is scanned inside,
    so that a message starting in it is never split between two reads.
    """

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
            if b != STX_V1 and b != STX_V2:
                i = next_marker(buf, i)
                continue
            if n - i < header_length(buf, i):
                break
            if header_problem(buf, i) is not None:
                i = next_marker(buf, i + 1)
                continue
            length = frame_length(buf, i)
            if n - i < length:
                if first_message(buf, i + 1) < 0:
                    break
                i = next_marker(buf, i + 1)  # cut short by a whole message: pass it on
                continue
            if not checksum_ok(buf, i):
                # Not a frame: one may start inside it (and end beyond it).
                i = next_marker(buf, i + 1)
                continue
            i += length
        out = bytes(buf[:i])
        del buf[:i]
        return out


def parse_host_port(text: str, context: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT``, ``PORT``) as (host, port); HOST defaults to 127.0.0.1.

    ValueError, with `context` (what is being parsed) leading its message,
    for a port that is not a decimal number within 0..65535.
    """
    host, sep, port_text = text.rpartition(":")
    if not sep:
        host, port_text = "", text
    if not (port_text.isascii() and port_text.isdigit()):
        raise ValueError(f"{context}: port {port_text!r} is not a number (expected HOST:PORT)")
    port = int(port_text)
    if port > 65535:
        raise ValueError(f"{context}: port {port} out of range 0..65535")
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
    host, port = parse_host_port(rest, repr(url))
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
    __slots__ = ("sock", "framer", "backlog", "sending_done")

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.framer = FrameReassembler()
        self.backlog = bytearray()
        # The client shut down its sending side: nothing more to read, but
        # it may still be reading what the vehicle sends.
        self.sending_done = False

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
    """TCP server endpoint; up to `MAX_TCP_CLIENTS` clients at once."""

    def __init__(self, scheme: str, host: str, port: int) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
            sock.listen(_LISTEN_BACKLOG)
            sock.setblocking(False)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        self._clients: list[_TcpClient] = []
        self._first_reader = 0
        #: Connections closed at once because `MAX_TCP_CLIENTS` were connected.
        self.refused_clients = 0
        self.url = f"{scheme}:{host}:{sock.getsockname()[1]}"

    @property
    def client_count(self) -> int:
        return len(self._clients)

    def _accept(self) -> None:
        # At most a backlog's worth per call: a connect storm cannot hold the loop.
        for _ in range(_LISTEN_BACKLOG + 1):
            try:
                conn, _ = self._sock.accept()
            except OSError:  # nothing pending (BlockingIOError), or no descriptor left
                return
            if len(self._clients) >= MAX_TCP_CLIENTS:
                conn.close()
                self.refused_clients += 1
                continue
            conn.setblocking(False)
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._clients.append(_TcpClient(conn))

    def _drop(self, client: _TcpClient) -> None:
        self._clients.remove(client)
        client.sock.close()

    def read(self) -> bytes:
        self._accept()
        clients = self._clients
        if not clients:
            return b""
        # An equal share each, the first reader rotating, so that one
        # flooding client cannot starve the others.
        share = READ_BUDGET_BYTES // len(clients)
        start = self._first_reader % len(clients)
        self._first_reader = start + 1
        out = bytearray()
        for client in clients[start:] + clients[:start]:
            if client.sending_done:
                continue
            try:
                data = client.sock.recv(share)
            except (BlockingIOError, InterruptedError):
                continue
            except OSError:
                self._drop(client)
                continue
            if data:
                out += client.framer.feed(data)
            else:
                client.sending_done = True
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
    """Shared datagram handling: the budgeted read, per-source reassembly,
    the peer to send to."""

    def __init__(self, sock: socket.socket, peer: tuple[str, int] | None) -> None:
        self._sock = sock
        self._peer = peer
        self._framers: dict[tuple[str, int], FrameReassembler] = {}

    def _heard(self, addr: tuple[str, int], frames: bytes) -> None:
        """Whole frames (and stray bytes) `frames` came from `addr`."""

    def read(self) -> bytes:
        out = bytearray()
        framers = self._framers
        while len(out) < READ_BUDGET_BYTES:
            try:
                # A datagram longer than the budget is cut: MAVLink senders
                # keep theirs within a network packet (about 1500 bytes).
                data, addr = self._sock.recvfrom(READ_BUDGET_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                # An ICMP error reported on the socket: nothing to read.
                break
            framer = framers.get(addr)
            if framer is None:
                if len(framers) >= MAX_UDP_SOURCES:
                    # The oldest source's partial frame is forgotten.
                    del framers[next(iter(framers))]
                framer = framers[addr] = FrameReassembler()
            frames = framer.feed(data)
            if framer.idle:
                del framers[addr]
            if frames:
                self._heard(addr, frames)
                out += frames
        return bytes(out)

    def write(self, data: bytes) -> int:
        if self._peer is None or not data:
            return 0
        try:
            for start, end in datagrams(data):
                self._sock.sendto(data[start:end], self._peer)
        except OSError:
            return 0
        return len(data)

    def close(self) -> None:
        self._sock.close()


def datagrams(data: bytes, limit: int = DATAGRAM_BYTES) -> list[tuple[int, int]]:
    """(start, end) of the datagrams `data` (whole MAVLink frames) goes in.

    Cut at frame boundaries into pieces of at most `limit` bytes; a single
    frame longer than that, or bytes that are not a frame, go as they are.
    """
    out = []
    start = i = 0
    n = len(data)
    while i < n and data[i] in (STX_V1, STX_V2):
        length = frame_length(data, i)
        if length <= 0:
            break
        if i + length - start > limit and i > start:
            out.append((start, i))
            start = i
        i += length
    out.append((start, n))
    return out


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
    """Listens; replies to the last source of a valid MAVLink message."""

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
        """The address writes go to (None until a peer has sent a valid message)."""
        return self._peer

    def _heard(self, addr: tuple[str, int], frames: bytes) -> None:
        if addr != self._peer and first_message(frames) >= 0:
            self._peer = addr
