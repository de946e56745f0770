"""The emulated XBee radio pair: the station module and the link to the vehicle.

The vehicle's module runs transparently: each write on its UART is one radio
packet. The station's module runs in Digi API mode 1 or 2 and is what the
operator's host software talks to (XBEE.md): it answers AT commands, turns
vehicle packets into Receive Packet frames (0x80 for 802.15.4, 0x90 for
ZigBee), and forwards Transmit Requests to the vehicle. Everything is paced
in simulated time; nothing here reads the wall clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from sitl.radio import api_frames as af
from sitl.radio.transport import StationPort

# Hardware and firmware versions reported by HV/VR (digi-xbee picks the
# protocol from them): XBee Series 1 802.15.4, XBee ZB router API.
PROTOCOL_802_15_4 = 0
PROTOCOL_ZIGBEE = 1
_VERSIONS = {PROTOCOL_802_15_4: (0x1746, 0x10EF), PROTOCOL_ZIGBEE: (0x1946, 0x23A7)}

# BD values 0..7 and the rates they select.
BAUD_RATES = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200)

OUI = 0x0013A200                      # Digi's SH
STATION_SL = 0x40C0FFEE               # station module's SL
VEHICLE_SL = 0x40C0FFED               # vehicle module's SL
VEHICLE_NET_ADDR = 0x0000             # ZigBee: the vehicle is the coordinator
STATION_NET_ADDR = 0x7A3C             # ZigBee: the station joined as a router
NODE_ID = b"HYTAQ GCS"

# AT command status bytes.
AT_OK = 0
AT_ERROR = 1
AT_INVALID_COMMAND = 2
AT_INVALID_PARAMETER = 3

# A reply never leaves sooner than this after its request ended (XBEE.md).
REPLY_DELAY_S = 0.001

# Bytes from the host are read at the serial rate, with at most this much of
# the line's time saved up between two updates (the rest waits in the kernel).
INPUT_BURST_S = 0.05


@dataclass(frozen=True, slots=True)
class Register:
    """One AT register: `width` bytes big-endian (0 = text), writable or not."""

    default: int | bytes
    width: int = 0
    writable: bool = True


def _registers(protocol: int) -> dict[str, Register]:
    """The station module's AT registers for `protocol` (AP, BD, DB are live)."""
    hv, vr = _VERSIONS[protocol]
    common = {
        "HV": Register(hv, 2, False),
        "VR": Register(vr, 2, False),
        "SH": Register(OUI, 4, False),
        "SL": Register(STATION_SL, 4, False),
        "NI": Register(NODE_ID),
        "SM": Register(0, 1),
        "SS": Register(0, 2, False),
        "CH": Register(0x0C, 1),
        "DH": Register(OUI, 4),
        "DL": Register(VEHICLE_SL, 4),
        "AI": Register(0, 1, False),
        "PL": Register(4, 1),
        "RR": Register(0, 1),
    }
    if protocol == PROTOCOL_ZIGBEE:
        common.update({
            "MY": Register(STATION_NET_ADDR, 2, False),
            "CE": Register(0, 1),
            "ID": Register(0, 8),
            "OP": Register(0x1A2B3C4D5E6F7081, 8, False),
            "OI": Register(0x3C4D, 2, False),
            "NP": Register(84, 2, False),
        })
    else:
        common.update({
            # 0xFFFE: 64-bit addressing, so packets arrive as RX64 (0x80).
            "MY": Register(0xFFFE, 2),
            "CE": Register(1, 1),
            "ID": Register(0x3332, 2),
            "MM": Register(0, 1),
            "NP": Register(100, 2, False),
        })
    return common


class StationModule:
    """The station XBee: AT registers and the handling of one API frame.

    No timing: :meth:`handle` returns the reply frames' data and leaves
    payloads for the vehicle in :attr:`to_vehicle`; the link paces both.
    """

    def __init__(self, api_mode: int, protocol: int, baud: int) -> None:
        self.api_mode = api_mode
        self.baud = baud
        self.protocol = protocol
        self.registers: dict[str, Register] = {}
        self.values: dict[str, bytes] = {}
        self.queued: dict[str, bytes] = {}
        self.rssi_dbm = -40
        self.to_vehicle = bytearray()
        self.at_commands = 0
        self.tx_requests = 0
        self.unsupported_frames = 0
        self.short_frames = 0
        self.set_protocol(protocol)

    def set_protocol(self, protocol: int) -> None:
        """Switch firmware (802.15.4 or ZigBee); registers go back to defaults."""
        if protocol not in _VERSIONS:
            raise ValueError(f"XBee protocol must be 0 (802.15.4) or 1 (ZigBee), not {protocol}")
        self.protocol = protocol
        self.registers = _registers(protocol)
        self.values = {
            name: reg.default if isinstance(reg.default, bytes) else reg.default.to_bytes(reg.width, "big")
            for name, reg in self.registers.items()
        }
        self.queued.clear()

    @property
    def vehicle_addr64(self) -> int:
        """The vehicle module's 64-bit address (source of its packets)."""
        return (OUI << 32) | VEHICLE_SL

    def rx_frame_data(self, payload: bytes) -> bytes:
        """Frame data announcing a vehicle packet, per protocol."""
        if self.protocol == PROTOCOL_ZIGBEE:
            # Options 0x01: packet acknowledged (unicast).
            return af.zigbee_rx_frame_data(self.vehicle_addr64, VEHICLE_NET_ADDR, 0x01, payload)
        return af.rx64_frame_data(self.vehicle_addr64, self.rssi_dbm, 0x00, payload)

    def handle(self, frame: bytes) -> list[bytes]:
        """Act on one frame from the host; returns the reply frames' data."""
        ftype = frame[0]
        if ftype in (af.AT_COMMAND, af.AT_COMMAND_QUEUE):
            return self._at_command(frame, queue=ftype == af.AT_COMMAND_QUEUE)
        zigbee = self.protocol == PROTOCOL_ZIGBEE
        if ftype == af.TRANSMIT_REQUEST and zigbee:
            return self._transmit(frame, header=14)
        if ftype in (af.TX_REQUEST_64, af.TX_REQUEST_16) and not zigbee:
            return self._transmit(frame, header=11 if ftype == af.TX_REQUEST_64 else 5)
        self.unsupported_frames += 1
        return []

    def _transmit(self, frame: bytes, header: int) -> list[bytes]:
        """Forward a Transmit Request's payload; status success (id 0: none)."""
        if len(frame) < header:
            self.short_frames += 1
            return []
        self.tx_requests += 1
        self.to_vehicle += frame[header:]
        frame_id = frame[1]
        if frame_id == 0:
            return []
        if self.protocol == PROTOCOL_ZIGBEE:
            return [af.transmit_status_frame_data(frame_id, VEHICLE_NET_ADDR)]
        return [af.tx_status_frame_data(frame_id)]

    def _at_command(self, frame: bytes, queue: bool) -> list[bytes]:
        """Query or set a register; 0x09 writes wait for AC or the next 0x08."""
        if len(frame) < 4:
            self.short_frames += 1
            return []
        self.at_commands += 1
        frame_id = frame[1]
        command = bytes(frame[2:4])
        name = command.decode("ascii", "replace").upper()
        param = bytes(frame[4:])
        status, value = self._execute(name, param, queue)
        if frame_id == 0:
            return []
        return [af.at_response_frame_data(frame_id, command, status, value)]

    def _execute(self, name: str, param: bytes, queue: bool) -> tuple[int, bytes]:
        """Status and value of one AT command."""
        if name in ("WR", "AC"):
            if name == "AC" or not queue:
                self._apply_queued()
            return AT_OK, b""
        if name == "AP":
            return self._live(param, queue, name, self.api_mode, 1, (1, 2))
        if name == "BD":
            index = BAUD_RATES.index(self.baud) if self.baud in BAUD_RATES else self.baud
            return self._live(param, queue, name, index, 4, range(len(BAUD_RATES)))
        if name == "DB":
            if param:
                return AT_ERROR, b""
            return AT_OK, bytes((min(255, max(0, -self.rssi_dbm)),))
        reg = self.registers.get(name)
        if reg is None:
            return AT_INVALID_COMMAND, b""
        if not param:
            return AT_OK, self.values[name]
        if not reg.writable:
            return AT_ERROR, b""
        if reg.width == 0:
            if len(param) > 20:
                return AT_INVALID_PARAMETER, b""
            stored = param
        else:
            number = int.from_bytes(param, "big")
            if number >= 1 << (8 * reg.width):
                return AT_INVALID_PARAMETER, b""
            stored = number.to_bytes(reg.width, "big")
        self._store(name, stored, queue)
        return AT_OK, b""

    def _live(self, param: bytes, queue: bool, name: str, current: int, width: int,
              valid: range | tuple[int, ...]) -> tuple[int, bytes]:
        """AP and BD: registers that change how the serial line works."""
        if not param:
            return AT_OK, current.to_bytes(width, "big")
        number = int.from_bytes(param, "big")
        if number not in valid:
            return AT_INVALID_PARAMETER, b""
        self._store(name, bytes((number,)), queue)
        return AT_OK, b""

    def _store(self, name: str, value: bytes, queue: bool) -> None:
        """Keep a written value; an 0x08 write also applies what was queued."""
        self.queued[name] = value
        if not queue:
            self._apply_queued()

    def _apply_queued(self) -> None:
        """Apply the queued register writes (AC)."""
        for name, value in self.queued.items():
            if name == "AP":
                self.api_mode = value[0]
            elif name == "BD":
                self.baud = BAUD_RATES[value[0]]
            else:
                self.values[name] = value
        self.queued.clear()


class VehicleUart:
    """The vehicle module's UART as the firmware sees it (hal.SerialPort).

    What the station sends waits in a receive buffer of `rx_buffer_bytes`
    until the firmware reads it; bytes that arrive when it is full are
    dropped and counted in :attr:`rx_dropped_bytes`, as a UART overruns.
    """

    def __init__(self, link: XbeeLink, rx_buffer_bytes: int = 512) -> None:
        self._link = link
        self._rx = bytearray()
        self.rx_buffer_bytes = rx_buffer_bytes
        self.rx_dropped_bytes = 0

    def write(self, data: bytes) -> int:
        """Send `data` as one radio packet; 0 if the radio dropped it (full)."""
        return self._link._send_record(data)

    def read(self) -> bytes:
        """Payloads of the station's Transmit Requests received so far."""
        if not self._rx:
            return b""
        data = bytes(self._rx)
        self._rx.clear()
        return data

    def _receive(self, data: bytes | bytearray) -> None:
        """Bytes from the station's radio; what does not fit is lost."""
        room = self.rx_buffer_bytes - len(self._rx)
        if len(data) > room:
            self.rx_dropped_bytes += len(data) - max(0, room)
            data = data[:max(0, room)]
        self._rx += data


class XbeeLink:
    """The vehicle and station radios and the station's serial line.

    Parameters
    ----------
    station_port
        The station module's serial interface (see :mod:`sitl.radio.transport`).
    api_mode : int
        1 (API) or 2 (API with escaping), ``XBEE_API``.
    protocol : int
        0 (802.15.4) or 1 (ZigBee), ``XBEE_PROTO``.
    baud : int
        Serial rate of both modules (8N1), ``XBEE_BAUD``.
    loss_percent : float
        Percentage of radio packets lost on the air, ``SIM_XBEE_LOSS``.
    seed : int
        Seed of the loss generator.
    buffer_bytes : int
        Station serial transmit buffer for vehicle records: a record that
        does not fit on top of the records still waiting for the serial line
        is dropped whole.
    reply_buffer_bytes : int
        The same for the module's replies to the host (AT responses, transmit
        status): a host that asks faster than the line answers loses replies,
        counted, and never the records' place.

    The simulator calls :meth:`update` every loop with the simulated time;
    the firmware writes each record with one ``vehicle_uart.write()``.
    Packets written between two updates leave at the time of the earlier one.
    Records and replies take turns on the serial line when both wait, so
    neither starves the other; the modem-status greeting goes first.
    """

    def __init__(self, station_port: StationPort, api_mode: int = 2, protocol: int = 0,
                 baud: int = 57600, loss_percent: float = 0.0, seed: int = 0,
                 buffer_bytes: int = 256, reply_buffer_bytes: int = 512) -> None:
        self.port = station_port
        self.module = StationModule(api_mode, protocol, baud)
        self.loss_percent = 0.0
        self.buffer_bytes = buffer_bytes
        self.reply_buffer_bytes = reply_buffer_bytes
        self.vehicle_uart = VehicleUart(self)
        self._rng = np.random.default_rng(seed)
        self._parser = af.FrameParser(escaped=api_mode == 2)
        self._now_s = 0.0
        self._input_s = 0.0         # simulated time up to which the input credit is counted
        self._input_credit = 0.0    # bytes the serial line has carried in and not yet read
        self._line_free_s = 0.0     # when the station serial line is next idle
        self._greeting: bytes | None = None                # modem status, before anything else
        self._records: deque[tuple[bytes, float]] = deque()   # (encoded frame, ready_s)
        self._replies: deque[tuple[bytes, float]] = deque()
        self._record_bytes = 0      # unsent bytes of queued records (the head's included)
        self._reply_bytes = 0
        self._head = b""            # the frame on the line, partly sent
        self._head_sent = 0
        self._head_is_record = False
        self._connections_seen = 0
        self.records_sent = 0
        self.records_dropped_full = 0
        self.records_lost = 0
        self.replies_dropped = 0
        self.set_config(api_mode=api_mode, protocol=protocol, baud=baud,
                        loss_percent=loss_percent)

    @property
    def api_mode(self) -> int:
        """Current API mode (XBEE_API, or an AP write from the station)."""
        return self.module.api_mode

    @property
    def queued_bytes(self) -> int:
        """Bytes still waiting for the station serial line."""
        greeting = len(self._greeting) if self._greeting else 0
        return self._record_bytes + self._reply_bytes + greeting

    @property
    def baud(self) -> int:
        """Current serial rate (XBEE_BAUD, or a BD write from the station)."""
        return self.module.baud

    def set_config(self, api_mode: int | None = None, protocol: int | None = None,
                   baud: int | None = None, loss_percent: float | None = None) -> None:
        """Change parameters at run time (None keeps the current value)."""
        if api_mode is not None:
            if api_mode not in (1, 2):
                raise ValueError(f"XBee API mode must be 1 or 2, not {api_mode}")
            self.module.api_mode = api_mode
        if protocol is not None and protocol != self.module.protocol:
            self.module.set_protocol(protocol)
        if baud is not None:
            if baud <= 0:
                raise ValueError(f"XBee baud rate must be positive, not {baud}")
            self.module.baud = int(baud)
        if loss_percent is not None:
            self.loss_percent = min(100.0, max(0.0, float(loss_percent)))

    @property
    def stats(self) -> dict:
        """Counters: records, replies, station requests and dropped input by reason."""
        module = self.module
        bad = dict(self._parser.drops)
        bad["short"] = module.short_frames
        bad["unsupported"] = module.unsupported_frames
        return {
            "records_sent": self.records_sent,
            "records_dropped_full": self.records_dropped_full,
            "records_lost": self.records_lost,
            "replies_dropped": self.replies_dropped,
            "tx_requests": module.tx_requests,
            "to_vehicle_dropped_bytes": self.vehicle_uart.rx_dropped_bytes,
            "at_commands": module.at_commands,
            "bad_frames": bad,
            "connections": self.port.connection_count,
        }

    def _send_record(self, payload: bytes) -> int:
        """Queue one vehicle packet for the station, or drop it whole."""
        if not payload:
            return 0
        if self.loss_percent > 0.0 and self._rng.random() * 100.0 < self.loss_percent:
            self.records_lost += 1
            return len(payload)
        frame = af.encode_frame(self.module.rx_frame_data(payload), self.module.api_mode == 2)
        if self._record_bytes + len(frame) > self.buffer_bytes:
            self.records_dropped_full += 1
            return 0
        self._records.append((frame, self._now_s))
        self._record_bytes += len(frame)
        return len(payload)

    def _reply(self, frame: bytes, ready_s: float) -> None:
        """Queue one reply for the host, or drop it whole."""
        if self._reply_bytes + len(frame) > self.reply_buffer_bytes:
            self.replies_dropped += 1
            return
        self._replies.append((frame, ready_s))
        self._reply_bytes += len(frame)

    def update(self, now_s: float) -> None:
        """Advance the radios to simulated time `now_s` (s)."""
        self._now_s = now_s
        module = self.module
        port = self.port
        bytes_per_s = module.baud / 10.0
        if now_s > self._input_s:
            self._input_credit = min(self._input_credit + (now_s - self._input_s) * bytes_per_s,
                                     max(1.0, bytes_per_s * INPUT_BURST_S))
            self._input_s = now_s
        data = port.read(int(self._input_credit))
        self._input_credit -= len(data)
        connections = port.connection_count
        if connections != self._connections_seen:
            self._on_new_host(connections)
        parser = self._parser
        parser.escaped = module.api_mode == 2
        frames = parser.feed(data, now_s) if data else parser.expire(now_s)
        for frame in frames:
            # Replies use the mode in force when the request arrived.
            escaped = module.api_mode == 2
            for reply in module.handle(frame):
                self._reply(af.encode_frame(reply, escaped), now_s + REPLY_DELAY_S)
        if module.to_vehicle:
            self.vehicle_uart._receive(module.to_vehicle)
            module.to_vehicle.clear()
        port.flush()
        self._drain(now_s)

    def _on_new_host(self, connections: int) -> None:
        """A host opened the port: a fresh module greets it with a reset.

        Replies still waiting answered the previous host and are dropped; a
        record not started yet waits behind the greeting; the rest of a frame
        the previous host was receiving is not sent (it would reach the new
        host cut).
        """
        self._connections_seen = connections
        self._parser.reset()
        if self._head and not self._head_sent and self._head_is_record:
            self._records.appendleft((self._head, self._now_s))
        elif self._head:
            if self._head_is_record:
                self._record_bytes -= len(self._head) - self._head_sent
            else:
                self._reply_bytes -= len(self._head) - self._head_sent
        self._head = b""
        self._head_sent = 0
        self.replies_dropped += len(self._replies)
        self._replies.clear()
        self._reply_bytes = 0
        self._greeting = af.encode_frame(af.modem_status_frame_data(0), self.module.api_mode == 2)

    def _next_frame(self, now_s: float) -> tuple[bytes, float, bool] | None:
        """The frame to put on the line next: the greeting, else records and replies in turn."""
        if self._greeting is not None:
            frame, self._greeting = self._greeting, None
            self._reply_bytes += len(frame)
            return frame, now_s, False
        reply_ready = bool(self._replies) and self._replies[0][1] <= now_s
        record_ready = bool(self._records)
        if record_ready and (not reply_ready or not self._head_is_record):
            frame, ready_s = self._records.popleft()
            return frame, ready_s, True
        if reply_ready:
            frame, ready_s = self._replies.popleft()
            return frame, ready_s, False
        return None

    def _drain(self, now_s: float) -> None:
        """Send the bytes the serial line has carried by `now_s` (8N1)."""
        bytes_per_s = self.module.baud / 10.0
        port = self.port
        while True:
            if not self._head:
                if port.pending_bytes:
                    # The host has not taken the last frame: start no other.
                    self._line_free_s = max(self._line_free_s, now_s)
                    break
                nxt = self._next_frame(now_s)
                if nxt is None:
                    break
                self._head, ready_s, self._head_is_record = nxt
                self._line_free_s = max(self._line_free_s, ready_s)
            frame = self._head
            start_s = self._line_free_s
            if start_s > now_s:
                break
            sent = self._head_sent
            n = min(len(frame) - sent, int((now_s - start_s) * bytes_per_s + 1e-9))
            if n <= 0:
                break
            port.write(frame[sent:sent + n])
            self._line_free_s = start_s + n / bytes_per_s
            if self._head_is_record:
                self._record_bytes -= n
            else:
                self._reply_bytes -= n
            if sent + n < len(frame):
                self._head_sent = sent + n
                break
            self._head = b""
            self._head_sent = 0
            if self._head_is_record:
                self.records_sent += 1

