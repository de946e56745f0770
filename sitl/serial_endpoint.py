"""MAVLink on a serial port as the board has them: a pty paced at its baud rate.

``pty[:LINK][,BAUD]`` (SPEC §3, §10) opens a new pseudo-terminal whose slave
is the host's serial device (``/dev/pts/N``, and a symlink at LINK), raw
from the start. It stands in for the APM2.5's USB (115200, the default) or a
telemetry UART: the firmware writes into a UART transmit buffer of
`UART_TX_BUFFER_BYTES` that the line empties at BAUD/10 bytes per simulated
second (8N1), and the firmware asks `tx_space()` before queueing a periodic
message, as ArduPilot asks its UART, so that a slow link thins the streams
instead of losing frames. Host input crosses the same line the other way.

Everything moves in :meth:`PtyEndpoint.update`, which the simulation calls
every main loop with the simulated time, like the XBee link: nothing here
looks at the wall clock, and the vehicle's side is the same whether a host
has the port open or not (bytes for nobody are lost on the line). The host
may open, close and reopen the device at any time (:class:`PtyPort`).

A simulated SiK telemetry radio pair (:class:`TelemetryRadio`) can sit on
such a port (``SIM_RADIO_PORT``): both directions then cross a radio buffer
of `RADIO_BUFFER_BYTES`, an air link of ``SIM_RADIO_AIR`` kbit/s shared
by the two directions, seeded frame loss (``SIM_RADIO_LOSS``) and latency
(``SIM_RADIO_LAT_MS``); each radio sends RADIO_STATUS to its own side once
a second, with ``txbuf`` the free space of its buffer, which the firmware
uses to slow its streams as ArduPilot does.
"""

from __future__ import annotations

import os
from collections import deque
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.mavlink_framing import frame_length, next_marker
from sitl.endpoints import FrameReassembler
from sitl.radio.transport import PtyPort, is_stale_pty_link

DEFAULT_BAUD = 115200
MIN_BAUD = 300
MAX_BAUD = 4_000_000
#: The firmware's UART buffers (bytes), as ArduPilot gives a MAVLink port.
UART_TX_BUFFER_BYTES = 512
UART_RX_BUFFER_BYTES = 4096
#: What the pty accepts from the host before the line has carried it.
HOST_INPUT_BYTES = 65536
#: Each SiK radio's serial buffer of bytes waiting for the air (bytes).
RADIO_BUFFER_BYTES = 2048
RADIO_STATUS_PERIOD_US = 1_000_000
#: SiK radios identify as system '3', component 'D'.
RADIO_SYSID = 51
RADIO_COMPID = 68
RADIO_NOISE = 40
RADIO_RSSI_CLEAR = 200
RADIO_RSSI_JITTER = 3
PEAK_WINDOW_US = 1_000_000
_PEAK_RING = 1024
_US_PER_S = 1_000_000


def split_frames(data: bytes) -> list[bytes]:
    """`data` (whole frames and stray bytes) as a list of frames and stray runs."""
    out = []
    n = len(data)
    i = 0
    while i < n:
        b = data[i]
        if b != 0xFE and b != 0xFD:
            j = next_marker(data, i)
        else:
            length = frame_length(data, i)
            j = min(n, i + length) if length else n
        out.append(data[i:j])
        i = j
    return out


class SerialLine:
    """One direction of a UART at `baud` (8N1) behind a buffer of `capacity` bytes.

    A byte leaves when its ten bits have been shifted out, so in any span of
    simulated time the line carries at most baud/10 bytes per second. Time
    is integer microseconds, and the count exact (no drift). With
    `track_frames` (a line fed whole frames) it also knows `frame_left`, the
    bytes of the frame under way still to leave.
    """

    __slots__ = ("baud", "capacity", "_buf", "_start_us", "_sent", "bytes_dropped", "_frames",
                 "frame_left")

    def __init__(self, baud: int, capacity: int, track_frames: bool = False) -> None:
        self.baud = baud
        self.capacity = capacity
        self._buf = bytearray()
        self._start_us = 0   # when the current busy spell began
        self._sent = 0       # bytes carried since then
        self.bytes_dropped = 0
        self._frames: deque[int] | None = deque() if track_frames else None
        self.frame_left = 0

    @property
    def space(self) -> int:
        """Bytes the buffer can take now."""
        return self.capacity - len(self._buf)

    def push(self, data: bytes, now_us: int) -> int:
        """Buffer what fits of `data` (written at `now_us`); returns the bytes taken."""
        n = min(len(data), self.capacity - len(self._buf))
        self.bytes_dropped += len(data) - n
        if n <= 0:
            return 0
        if not self._buf:
            # Idle since the last byte left (or never busy): a new spell starts now.
            done_us = self._start_us + -(-self._sent * 10 * _US_PER_S // self.baud)
            if now_us >= done_us:
                self._start_us = now_us
                self._sent = 0
        taken = data[:n] if n < len(data) else data
        self._buf += taken
        if self._frames is not None:
            self._frames.extend(len(frame) for frame in split_frames(taken))
        return n

    def pull(self, now_us: int) -> bytes:
        """The bytes that have finished crossing the line by `now_us`."""
        buf = self._buf
        if not buf:
            return b""
        due = (now_us - self._start_us) * self.baud // (10 * _US_PER_S) - self._sent
        if due <= 0:
            return b""
        n = min(due, len(buf))
        out = bytes(buf[:n])
        del buf[:n]
        self._sent += n
        frames = self._frames
        if frames is not None:
            left = self.frame_left
            while n:
                if not left:
                    left = frames.popleft()
                step = min(n, left)
                left -= step
                n -= step
            self.frame_left = left
        return out

    def clear(self) -> None:
        """Drop what is buffered (counted as dropped)."""
        self.bytes_dropped += len(self._buf)
        self._buf.clear()
        if self._frames is not None:
            self._frames.clear()
            self.frame_left = 0


class AirLink:
    """One direction of the radio pair: the sender's buffer, the air, the receiver.

    Frames wait in the sending radio's buffer (a frame that does not fit is
    dropped whole, as an overflowing SiK buffer loses data), go on the air
    one after another at the link's share of the air rate, are lost with
    probability `loss_percent` (seeded), and come out of the receiving radio
    `latency_us` after they left. `frames_dropped` also counts frames the
    receiving radio's serial port had no room for.
    """

    def __init__(self, rng: np.random.Generator, buffer_bytes: int) -> None:
        self._rng = rng
        self.buffer_bytes = buffer_bytes
        self.bytes_per_s = 4000.0
        self.loss_percent = 0.0
        self.latency_us = 0
        self._queue: deque[bytes] = deque()
        self._queued_bytes = 0
        self._air_free_us = 0
        self._in_flight: deque[tuple[int, bytes]] = deque()
        self.frames_sent = 0
        self.frames_lost = 0
        self.frames_dropped = 0

    @property
    def free_percent(self) -> int:
        """Free space of the sending radio's buffer (%), RADIO_STATUS ``txbuf``."""
        return (self.buffer_bytes - self._queued_bytes) * 100 // self.buffer_bytes

    def push(self, data: bytes, now_us: int) -> None:
        """Frames (and stray bytes) the sending radio received from its serial port."""
        for frame in split_frames(data):
            if self._queued_bytes + len(frame) > self.buffer_bytes:
                self.frames_dropped += 1
                continue
            if not self._queue:
                self._air_free_us = max(self._air_free_us, now_us)
            self._queue.append(frame)
            self._queued_bytes += len(frame)

    def pull(self, now_us: int) -> bytes:
        """What the receiving radio has to hand to its serial port by `now_us`."""
        queue = self._queue
        while queue:
            frame = queue[0]
            end_us = self._air_free_us + int(len(frame) * _US_PER_S / self.bytes_per_s + 0.5)
            if end_us > now_us:
                break
            queue.popleft()
            self._queued_bytes -= len(frame)
            self._air_free_us = end_us
            if self.loss_percent > 0.0 and self._rng.random() * 100.0 < self.loss_percent:
                self.frames_lost += 1
            else:
                self.frames_sent += 1
                self._in_flight.append((end_us + self.latency_us, frame))
        flight = self._in_flight
        if not flight or flight[0][0] > now_us:
            return b""
        out = bytearray()
        while flight and flight[0][0] <= now_us:
            out += flight.popleft()[1]
        return bytes(out)


class TelemetryRadio:
    """A SiK-style radio pair: one on the vehicle's UART, one at the host.

    `down` carries the vehicle's frames to the host, `up` the host's to the
    vehicle. Each radio sends RADIO_STATUS to its own side every second:
    ``rssi`` what it hears, ``remrssi`` what the other radio hears, ``txbuf``
    the free space of its buffer (%), ``noise``/``remnoise`` the noise
    floors, ``rxerrors`` the frames it missed, ``fixed`` 0 (no ECC). The
    signal strength falls from `RADIO_RSSI_CLEAR` towards the noise floor
    as the loss rises: it is what a ground station shows; the loss itself
    is drawn frame by frame from ``SIM_RADIO_LOSS``.
    """

    def __init__(self, seed: int, channel: int) -> None:
        rng = np.random.default_rng([seed, 0x51C, channel])
        self._rng = rng
        self.down = AirLink(rng, RADIO_BUFFER_BYTES)
        self.up = AirLink(rng, RADIO_BUFFER_BYTES)
        self._air_mav = mavlink.MAVLink(None, RADIO_SYSID, RADIO_COMPID)
        self._ground_mav = mavlink.MAVLink(None, RADIO_SYSID, RADIO_COMPID)
        self._next_status_us = 0
        self.loss_percent = 0.0
        self.latency_ms = 0
        self.air_kbps = 64
        self.status_sent = 0

    def set_config(self, loss_percent: float, latency_ms: int, air_kbps: int) -> None:
        """``SIM_RADIO_LOSS`` (%), ``SIM_RADIO_LAT_MS``, ``SIM_RADIO_AIR`` (kbit/s)."""
        self.loss_percent = min(100.0, max(0.0, float(loss_percent)))
        self.latency_ms = max(0, int(latency_ms))
        self.air_kbps = max(1, int(air_kbps))
        # Time-division: each direction gets half the air.
        share_bytes_per_s = self.air_kbps * 1000.0 / 8.0 / 2.0
        for link in (self.down, self.up):
            link.loss_percent = self.loss_percent
            link.latency_us = self.latency_ms * 1000
            link.bytes_per_s = share_bytes_per_s

    def _rssi(self) -> int:
        clear = RADIO_NOISE + (RADIO_RSSI_CLEAR - RADIO_NOISE) * (1.0 - self.loss_percent / 100.0)
        jitter = int(self._rng.integers(-RADIO_RSSI_JITTER, RADIO_RSSI_JITTER + 1))
        return max(0, min(254, int(round(clear)) + jitter))

    def status_due(self, now_us: int) -> tuple[bytes, bytes] | None:
        """RADIO_STATUS for the vehicle and for the host, once a second; else None."""
        if now_us < self._next_status_us:
            return None
        self._next_status_us = now_us + RADIO_STATUS_PERIOD_US
        air_rssi, ground_rssi = self._rssi(), self._rssi()
        to_vehicle = self._pack(self._air_mav, air_rssi, ground_rssi, self.down.free_percent,
                                self.up.frames_lost)
        to_host = self._pack(self._ground_mav, ground_rssi, air_rssi, self.up.free_percent,
                             self.down.frames_lost)
        self.status_sent += 1
        return to_vehicle, to_host

    @staticmethod
    def _pack(mav: mavlink.MAVLink, rssi: int, remrssi: int, txbuf: int, rxerrors: int) -> bytes:
        msg = mav.radio_status_encode(rssi, remrssi, txbuf, RADIO_NOISE, RADIO_NOISE,
                                      rxerrors & 0xFFFF, 0)
        frame = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return frame


class HostWriter:
    """Hands the line's bytes to the host's pty in whole frames only.

    A host that stops reading fills the pty: the frame it was taking is
    finished as soon as there is room again, and frames that start meanwhile
    are dropped whole (`frames_dropped`), as are frames under way while no
    host is there, so a host that resumes, or opens the port mid-frame,
    never sees half a frame. (The board's USB does not cut frames either.)
    """

    def __init__(self, port: PtyPort) -> None:
        self._port = port
        self._owed = bytearray()  # the rest of a frame the pty took only part of
        self._dropping = True     # the frame under way is not for this host
        self.frames_dropped = 0

    def _write(self, data: bytes) -> int:
        """Bytes of `data` the pty took: all of it, or none while earlier bytes still wait.

        The port keeps what the kernel cannot take yet and never cuts it, so
        `data` (at most the rest of one frame, or whole frames) goes only when
        nothing waits before it.
        """
        port = self._port
        port.flush()
        if port.pending_bytes:
            return 0
        before = port.bytes_discarded
        port.write(data)
        return len(data) - (port.bytes_discarded - before)

    def deliver(self, out: bytes, continued: int) -> None:
        """The line's next bytes, of which the first `continued` end the frame under way."""
        connected = self._port.connected
        owed = self._owed
        if owed:
            if connected:
                del owed[:self._write(bytes(owed))]
            else:
                owed.clear()
        head = out[:continued]
        if head and not self._dropping:
            self._emit(head)
        for frame in split_frames(out[continued:]) if len(out) > continued else ():
            self._dropping = not self._port.connected or bool(owed)
            if self._dropping:
                self.frames_dropped += self._port.connected
            else:
                self._emit(frame)

    def _emit(self, data: bytes) -> None:
        owed = self._owed
        if owed:
            owed += data
            return
        taken = self._write(data)
        if taken < len(data):
            owed += data[taken:]


def _push_frames(line: SerialLine, data: bytes, now_us: int) -> tuple[int, int]:
    """Buffer the whole frames of `data` that fit on `line`: (bytes taken, frames refused)."""
    if len(data) <= line.space:
        return line.push(data, now_us), 0
    taken = refused = 0
    for frame in split_frames(data):
        if len(frame) <= line.space:
            taken += line.push(frame, now_us)
        else:
            refused += 1
    return taken, refused


def parse_pty_url(url: str) -> tuple[str | None, int]:
    """``pty[:LINK][,BAUD]`` -> (LINK or None, BAUD); ValueError when malformed."""
    scheme, _, rest = url.partition(":")
    baud = DEFAULT_BAUD
    head, sep, tail = (rest if rest else scheme).rpartition(",")
    if sep:
        if not tail.isdigit():
            raise ValueError(f"{url!r}: baud rate {tail!r} is not a number (pty[:LINK][,BAUD])")
        baud = int(tail)
        if not MIN_BAUD <= baud <= MAX_BAUD:
            raise ValueError(f"{url!r}: baud rate {baud} out of range {MIN_BAUD}..{MAX_BAUD}")
        if rest:
            rest = head
        else:
            scheme = head
    if scheme != "pty":
        raise ValueError(f"{url!r}: expected pty[:LINK][,BAUD]")
    return rest or None, baud


def _check_link(url: str, link: str) -> None:
    """Refuse a LINK that is something else's (:func:`is_stale_pty_link` says what is ours),
    or one in a directory that does not exist."""
    path = Path(link)
    if os.path.lexists(path) and not is_stale_pty_link(path):
        raise ValueError(f"{url!r}: {link} exists and is not ours (remove it, or choose another LINK)")
    if not path.parent.is_dir():
        raise ValueError(f"{url!r}: no directory {path.parent} for the link")


class PtyEndpoint:
    """A MAVLink channel on a new pseudo-terminal, paced at its baud rate.

    ``url`` is ``pty:/dev/pts/N`` (what READY shows); `link` the symlink, if
    any. The firmware's :meth:`write` fills the UART transmit buffer with
    whole frames (what does not fit is refused whole and counted), and
    :meth:`read` returns whole frames that have crossed the line from the
    host. :meth:`update` moves the bytes; `radio` (None, or a
    :class:`TelemetryRadio`) sits between the line and the host.
    """

    def __init__(self, url: str) -> None:
        link, baud = parse_pty_url(url)
        if link is not None:
            _check_link(url, link)
        self._port = PtyPort(link)
        self.device = self._port.device
        self.link = link
        self.url = f"pty:{self.device}"
        self.baud = baud
        self.radio: TelemetryRadio | None = None
        self._now_us = 0
        # Vehicle -> host: the UART, then (with a radio) the ground radio's port.
        self._uart_tx = SerialLine(baud, UART_TX_BUFFER_BYTES, track_frames=True)
        self._to_host = SerialLine(baud, RADIO_BUFFER_BYTES, track_frames=True)
        self._host_out = HostWriter(self._port)
        self._down_joiner = FrameReassembler()
        # Host -> vehicle: the host's line (to the ground radio, or straight to the UART).
        self._host_joiner = FrameReassembler()
        self._from_host = SerialLine(baud, HOST_INPUT_BYTES)
        self._up_joiner = FrameReassembler()
        self._uart_rx = SerialLine(baud, UART_RX_BUFFER_BYTES)
        self._rx_joiner = FrameReassembler()
        self._rx_frames = bytearray()
        self._connected = False
        self.frames_refused = 0
        self.bytes_to_host = 0
        self.bytes_from_host = 0
        self.peak_bytes_per_s = 0
        self._ring_t = [0] * _PEAK_RING
        self._ring_b = [0] * _PEAK_RING
        self._ring_head = 0
        self._ring_tail = 0

    # ---- the HAL's SerialPort ------------------------------------------------------
    def read(self) -> bytes:
        """Whole frames from the host that have crossed the line."""
        if not self._rx_frames:
            return b""
        data = bytes(self._rx_frames)
        self._rx_frames.clear()
        return data

    def write(self, data: bytes) -> int:
        """Queue whole frames for the line; returns the bytes taken (all, or fewer if full)."""
        taken, refused = _push_frames(self._uart_tx, data, self._now_us)
        self.frames_refused += refused
        return taken

    def tx_space(self) -> int:
        """Bytes the UART transmit buffer can take now."""
        return self._uart_tx.space

    def close(self) -> None:
        """Close the pty and remove the symlink."""
        self._port.close()

    # ---- the simulation's side -----------------------------------------------------
    @property
    def host_connections(self) -> int:
        """How many times a host has opened the port."""
        return self._port.connection_count

    def set_radio(self, radio: TelemetryRadio | None) -> None:
        """Put a telemetry radio on this port (None takes it off, with what it held)."""
        if radio is not self.radio:
            self._to_host.clear()
            self._down_joiner = FrameReassembler()
            self._up_joiner = FrameReassembler()
        self.radio = radio

    def update(self, now_us: int) -> None:
        """Move the bytes the line (and radio) carry by simulated time `now_us` (us)."""
        self._now_us = now_us
        radio = self.radio
        # Host -> vehicle.
        data = self._port.read()
        connected = self._port.connected
        if connected != self._connected:
            self._connected = connected
            self._host_joiner = FrameReassembler()  # a departed host's half frame is not the next one's
        if data:
            self.bytes_from_host += len(data)
            whole = self._host_joiner.feed(data)
            if whole:
                self._from_host.push(whole, now_us)
        if radio is None:
            self._uart_rx.push(self._from_host.pull(now_us), now_us)
        else:
            carried = self._from_host.pull(now_us)
            if carried:
                radio.up.push(self._up_joiner.feed(carried), now_us)
            arrived = radio.up.pull(now_us)
            if arrived:
                radio.up.frames_dropped += _push_frames(self._uart_rx, arrived, now_us)[1]
            status = radio.status_due(now_us)
            if status is not None:
                self._uart_rx.push(status[0], now_us)
                self._to_host.push(status[1], now_us)
        delivered = self._uart_rx.pull(now_us)
        if delivered:
            self._rx_frames += self._rx_joiner.feed(delivered)
        # Vehicle -> host.
        continued = self._uart_tx.frame_left
        out = self._uart_tx.pull(now_us)
        if radio is not None:
            if out:
                radio.down.push(self._down_joiner.feed(out), now_us)
            arrived = radio.down.pull(now_us)
            if arrived:
                radio.down.frames_dropped += _push_frames(self._to_host, arrived, now_us)[1]
            continued = self._to_host.frame_left
            out = self._to_host.pull(now_us)
        if out:
            self.bytes_to_host += len(out)
            self._host_out.deliver(out, continued)
        self._note_peak(now_us)

    def _note_peak(self, now_us: int) -> None:
        """Largest number of bytes carried to the host in any simulated second."""
        t, b = self._ring_t, self._ring_b
        head = self._ring_head
        t[head] = now_us
        b[head] = self.bytes_to_host
        head = (head + 1) % _PEAK_RING
        self._ring_head = head
        tail = self._ring_tail
        if head == tail:
            tail = (tail + 1) % _PEAK_RING
        while True:
            nxt = (tail + 1) % _PEAK_RING
            if nxt == head or t[nxt] > now_us - PEAK_WINDOW_US:
                break
            tail = nxt
        self._ring_tail = tail
        carried = self.bytes_to_host - b[tail]
        if carried > self.peak_bytes_per_s:
            self.peak_bytes_per_s = carried

    def summary(self) -> str:
        """One line of counters for the operator (stderr, at exit)."""
        line = (f"serial {self.url} ({self.link or 'no link'}) at {self.baud} baud: "
                f"{self.bytes_to_host} B to the host (at most {self.peak_bytes_per_s} B in a "
                f"simulated second), {self.bytes_from_host} B from it, {self.host_connections} "
                f"host connection(s), {self._host_out.frames_dropped} frames it did not read in time; "
                f"{self.frames_refused} frames refused (UART buffer full), "
                f"{self._uart_rx.bytes_dropped + self._from_host.bytes_dropped} input bytes "
                f"dropped (overrun)")
        radio = self.radio
        if radio is not None:
            line += (f"\n  radio ({radio.loss_percent:g} % loss, {radio.latency_ms} ms, "
                     f"{radio.air_kbps} kbit/s): to the host {radio.down.frames_sent} frames, "
                     f"{radio.down.frames_lost} lost, {radio.down.frames_dropped} dropped (buffer full); "
                     f"from the host {radio.up.frames_sent} frames, {radio.up.frames_lost} lost, "
                     f"{radio.up.frames_dropped} dropped; {radio.status_sent} RADIO_STATUS each way")
        return line


def place_radio(ports: list, channel: int, seed: int, loss_percent: float, latency_ms: int,
                air_kbps: int) -> str | None:
    """Put the telemetry radio on `channel`'s serial port (-1: none), configured.

    A port keeps its radio (and its counters and random sequence) across
    configuration changes. Returns a warning when `channel` is not a serial
    port, else None.
    """
    for n, port in enumerate(ports):
        if isinstance(port, PtyEndpoint):
            if n != channel:
                port.set_radio(None)
                continue
            radio = port.radio or TelemetryRadio(seed, n)
            radio.set_config(loss_percent, latency_ms, air_kbps)
            port.set_radio(radio)
    if channel >= 0 and not (channel < len(ports) and isinstance(ports[channel], PtyEndpoint)):
        return f"SIM_RADIO_PORT {channel}: channel {channel} is not a serial port (--out pty)"
    return None
