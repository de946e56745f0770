"""The station module's serial interface: a pty, a raw TCP server, or nothing.

Every port is non-blocking and survives its host coming and going: bytes
written while no host is attached are discarded (a serial line with nobody
listening), and ``connection_count`` goes up each time a host attaches, which
is when the module greets it with a modem-status frame.

``read(max_bytes)`` takes at most what the serial line carried since the last
call; the rest waits in the kernel (the pty or socket buffer), which in the
end stops the host writing, as flow control would. What a host does not read
is never cut: bytes the kernel cannot take yet wait in :attr:`pending_bytes`
and go first at the next :meth:`flush`, and the radio starts no new frame
while any wait (whole frames or none).
"""

from __future__ import annotations

import errno
import os
import pty
import socket
import termios
import tty
from pathlib import Path
from typing import Protocol

_READ_CHUNK = 4096
# Bytes a port keeps for a host that is slow to read: far more than the one
# frame the radio may have started (it starts no other while any wait); only
# a writer that ignores pending_bytes reaches it, and then loses whole writes.
_PENDING_MAX = 4096


class StationPort(Protocol):
    """What the radio needs of the station's serial interface."""

    name: str
    connection_count: int

    @property
    def pending_bytes(self) -> int:
        """Bytes written that the host has not taken yet."""

    def read(self, max_bytes: int) -> bytes:
        """At most `max_bytes` from the host, without waiting."""

    def write(self, data: bytes) -> None:
        """Send `data` to the host."""

    def flush(self) -> None:
        """Send what waits, as far as the host takes it."""

    def close(self) -> None:
        """Release the port."""


class NullPort:
    """No station port (``--xbee none``): output is discarded, nothing comes in."""

    name = "none"
    connection_count = 0
    connected = False
    bytes_discarded = 0
    pending_bytes = 0

    def read(self, max_bytes: int = _READ_CHUNK) -> bytes:
        """Nothing ever arrives."""
        return b""

    def write(self, data: bytes) -> None:
        """Discard `data`."""
        self.bytes_discarded += len(data)

    def flush(self) -> None:
        """Nothing waits."""

    def close(self) -> None:
        """Nothing to release."""


def is_stale_pty_link(path: Path) -> bool:
    """Whether `path` is a dangling symlink into /dev/pts/: what a run killed before it
    could clean up leaves behind. Anything else at a LINK (a file, a link that resolves,
    a link elsewhere, possibly another emulator's live pty) is not ours to delete."""
    return path.is_symlink() and os.readlink(path).startswith("/dev/pts/") and not path.exists()


class PtyPort:
    """A pseudo-terminal whose slave is the station's serial device.

    The slave is put in raw mode before anyone can open it, so XON/XOFF
    (0x11/0x13), CR and other control bytes pass untouched, and again after
    each host closes it. A host is attached while the slave is open: the
    master then reads EAGAIN instead of EIO.

    Parameters
    ----------
    link : str or None
        Also create a symlink at this path. A dangling symlink into /dev/pts/
        there (left by a killed run) is replaced; anything else is an error.
    """

    def __init__(self, link: str | None = None) -> None:
        self._master, slave = pty.openpty()
        try:
            tty.setraw(slave)
            self.device = os.ttyname(slave)
        finally:
            os.close(slave)
        os.set_blocking(self._master, False)
        self._link: Path | None = None
        if link:
            try:
                self._make_link(Path(link))
            except (OSError, ValueError):
                os.close(self._master)
                raise
        self.name = str(self._link) if self._link else self.device
        self.connected = False
        self.connection_count = 0
        self.bytes_discarded = 0
        self._pending = bytearray()

    def _make_link(self, path: Path) -> None:
        """Symlink `path` to the pty; only a stale link (:func:`is_stale_pty_link`) is replaced."""
        if path.is_symlink():
            if not is_stale_pty_link(path):
                raise ValueError(f"{path} is a symlink to {os.readlink(path)}, not ours "
                                 "(only a stale link to a closed pty is replaced)")
            path.unlink()
        elif path.exists():
            raise ValueError(f"{path} exists and is not ours (not a symlink)")
        path.symlink_to(self.device)
        self._link = path

    @property
    def pending_bytes(self) -> int:
        """Bytes written that the host has not taken yet."""
        return len(self._pending)

    def read(self, max_bytes: int = _READ_CHUNK) -> bytes:
        """At most `max_bytes` from the host; also notices it attaching or leaving."""
        if max_bytes <= 0:
            return b""
        try:
            data = os.read(self._master, max_bytes)
        except BlockingIOError:
            self._set_connected(True)
            return b""
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._set_connected(False)
            return b""
        if data:
            self._set_connected(True)
        return data

    def write(self, data: bytes) -> None:
        """Send `data` to the host; with no host attached it is lost, as on a UART."""
        if not self.connected or len(self._pending) + len(data) > _PENDING_MAX:
            self.bytes_discarded += len(data)
            return
        self._pending += data
        self.flush()

    def flush(self) -> None:
        """Hand the kernel what it can take of the pending bytes."""
        if not self._pending:
            return
        try:
            n = os.write(self._master, self._pending)
        except BlockingIOError:
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._set_connected(False)
            return
        del self._pending[:n]

    def _set_connected(self, connected: bool) -> None:
        if connected and not self.connected:
            self.connection_count += 1
        elif not connected and self.connected:
            self.bytes_discarded += len(self._pending)
            self._pending.clear()
            self._reset_line()
        self.connected = connected

    def _reset_line(self) -> None:
        """After a host leaves: drop what it left unread, raw mode again.

        Bytes written just before the master noticed the hangup would
        otherwise reach the next host; and that host may have changed the
        line settings. Only the output is dropped, and the mode is set without
        a flush: the next host may already be attached and talking (it opened
        the line between the hangup and now), and its first request must not
        be lost.
        """
        try:
            termios.tcflush(self._master, termios.TCOFLUSH)
        except termios.error:
            pass
        try:
            fd = os.open(self.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return
        try:
            tty.setraw(fd, termios.TCSANOW)
        finally:
            os.close(fd)

    def close(self) -> None:
        """Close the pty and remove the symlink."""
        if self._link is not None:
            try:
                if self._link.is_symlink():
                    self._link.unlink()
            except OSError:
                pass
            self._link = None
        if self._master >= 0:
            os.close(self._master)
            self._master = -1


class TcpServerPort:
    """A raw TCP server (pyserial ``socket://HOST:PORT``), one host at a time.

    A connection that arrives while another is open waits in the backlog and
    is taken as soon as the first one closes.
    """

    def __init__(self, host: str, port: int) -> None:
        self._server = socket.create_server((host, port), backlog=4)
        self._server.setblocking(False)
        real_host, real_port = self._server.getsockname()[:2]
        self.name = f"tcp:{host}:{real_port}"
        self.address = (real_host, real_port)
        self._client: socket.socket | None = None
        self.connection_count = 0
        self.bytes_discarded = 0
        self._pending = bytearray()

    @property
    def connected(self) -> bool:
        """A host is attached."""
        return self._client is not None

    def _accept(self) -> None:
        try:
            client, _ = self._server.accept()
        except (BlockingIOError, InterruptedError):
            return
        client.setblocking(False)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        self.connection_count += 1

    @property
    def pending_bytes(self) -> int:
        """Bytes written that the host has not taken yet."""
        return len(self._pending)

    def _drop_client(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
        self.bytes_discarded += len(self._pending)
        self._pending.clear()

    def read(self, max_bytes: int = _READ_CHUNK) -> bytes:
        """At most `max_bytes` from the host; accepts a waiting host when none is attached."""
        if self._client is None:
            self._accept()
            if self._client is None:
                return b""
        if max_bytes <= 0:
            return b""
        try:
            data = self._client.recv(max_bytes)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self._drop_client()
            return b""
        if not data:
            self._drop_client()
        return data

    def write(self, data: bytes) -> None:
        """Send `data`; with no host attached it is lost."""
        if self._client is None or len(self._pending) + len(data) > _PENDING_MAX:
            self.bytes_discarded += len(data)
            return
        self._pending += data
        self.flush()

    def flush(self) -> None:
        """Hand the socket what it can take of the pending bytes."""
        if not self._pending or self._client is None:
            return
        try:
            n = self._client.send(self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self._drop_client()
            return
        del self._pending[:n]

    def close(self) -> None:
        """Close the client and the server socket."""
        self._drop_client()
        self._server.close()


def open_station_port(spec: str) -> NullPort | PtyPort | TcpServerPort:
    """Open the port named by an ``--xbee`` spec.

    ``pty``, ``pty:LINK``, ``tcp:HOST:PORT`` (port 0 picks a free one; the
    port's ``name`` shows the real one) or ``none``.

    Raises
    ------
    ValueError
        A malformed spec, or a LINK path taken by something else.
    OSError
        The pty or socket could not be opened (e.g. address in use).
    """
    kind, _, rest = spec.partition(":")
    if kind == "none" and not rest:
        return NullPort()
    if kind == "pty":
        try:
            return PtyPort(rest or None)
        except ValueError as e:
            raise ValueError(f"--xbee {spec}: {e}") from None
    if kind == "tcp":
        host, sep, port_text = rest.rpartition(":")
        host = host.strip("[]")
        if sep and host and port_text.isdigit() and int(port_text) <= 65535:
            return TcpServerPort(host, int(port_text))
    raise ValueError(f"bad --xbee value {spec!r}: expected pty, pty:LINK, tcp:HOST:PORT or none")
