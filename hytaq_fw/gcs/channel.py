"""One MAVLink channel: a serial port, its frame parser, encoders and counters.

Incoming bytes are split into MAVLink 1/2 frames here and decoded by
pymavlink's generated `ardupilotmega` code; outgoing messages are packed by
pymavlink into a per-channel buffer that `flush` hands to the port once per
GCS update. Each channel has its own sequence numbers, shared by the
`ardupilotmega` encoder and the `all`-dialect one used for the standard-modes
messages (AVAILABLE_MODES, CURRENT_MODE, AVAILABLE_MODES_MONITOR).

With MAVLink 2 signing on (`Channel.set_signing`), both encoders sign with
the channel's pymavlink signing state (link id = channel number), and the
parser checks each frame's signature (`hytaq_fw.gcs.signing`) before it is
decoded, by a decoder that knows no key.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pymavlink.dialects.v20 import all as mavlink_all
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.gcs.signing import SIGNING_DROP_REASONS, Signing
from hytaq_fw.hal import SerialPort, port_tx_space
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

COMPONENT_ID = mavlink.MAV_COMP_ID_AUTOPILOT1

DROP_REASONS = ("bad_crc", "truncated", "garbage", "unknown_id", *SIGNING_DROP_REASONS)


@dataclass(slots=True)
class ChannelStats:
    """Counters of one channel.

    `dropped` counts input dropped by reason: ``bad_crc`` (a frame failing
    its checksum, with unknown flags or a payload longer than its
    message's), ``truncated`` (a frame cut short by
    the start of the next one), ``garbage`` (runs of bytes outside any frame)
    and ``unknown_id`` (a well-formed frame of a message the dialect lacks);
    with signing on, ``unsigned``, ``bad_signature`` and ``replayed`` (see
    `hytaq_fw.gcs.signing`).
    `tx_dropped` counts frames the port refused (no peer, or its buffer full).
    """

    rx_frames: int = 0
    tx_frames: int = 0
    tx_dropped: int = 0
    dropped: dict[str, int] = field(default_factory=lambda: dict.fromkeys(DROP_REASONS, 0))


class FrameParser:
    """Splits a byte stream into frames and decodes them; never raises.

    Unlike pymavlink's own parser, a frame that fails its checksum costs only
    its start byte: scanning resumes inside it, so a truncated frame does not
    take the next good frame with it. Each start marker is judged by its
    header, then its checksum (computed in C), and only a frame that passes
    both is copied and decoded, so the work is linear in the bytes fed: at
    most one checksum over at most ``MAX_FRAME_BYTES`` per byte, one decode
    per message.
    """

    __slots__ = ("_mav", "_buf", "_dropped", "_pending", "_pending_end", "signing")

    def __init__(self, mav: mavlink.MAVLink, dropped: dict[str, int]) -> None:
        self._mav = mav
        self._buf = bytearray()
        self._dropped = dropped
        # A rejected frame whose reason is not known yet: if a good frame
        # starts inside its span it was truncated, otherwise `_pending`.
        self._pending: str | None = None
        self._pending_end = 0
        #: Checks signatures before decoding when set (signing on).
        self.signing: Signing | None = None

    def _settle(self, reason: str) -> None:
        self._dropped[reason] += 1
        self._pending = None

    def feed(self, data: bytes) -> list[mavlink.MAVLink_message]:
        """Decoded messages completed by `data`, in order."""
        buf = self._buf
        buf += data
        signing = self.signing
        n = len(buf)
        out = []
        i = 0
        while i < n:
            if self._pending is not None and i >= self._pending_end:
                self._settle(self._pending)
            b = buf[i]
            if b != STX_V1 and b != STX_V2:
                j = next_marker(buf, i)
                if self._pending is not None and j > self._pending_end:
                    self._settle(self._pending)
                if self._pending is None:
                    self._dropped["garbage"] += 1
                i = j
                continue
            # The header alone rejects most garbage, without waiting for the
            # rest of a frame that cannot be (and holding up what follows).
            if n - i < header_length(buf, i):
                break
            length = frame_length(buf, i)
            reason = header_problem(buf, i)
            if reason is None:
                if n - i < length:
                    # Wait for the rest, unless a whole message already
                    # starts inside it: then this frame was cut short (and
                    # another source's message is not held up behind it).
                    if first_message(buf, i + 1) < 0:
                        break
                    reason = "bad_crc"
                elif not checksum_ok(buf, i):
                    reason = "bad_crc"
                elif signing is not None and (refused := signing.check(buf, i, length)) is not None:
                    # A whole frame, refused: what follows it is not looked for inside it.
                    if self._pending is not None:
                        self._settle("truncated")
                    self._dropped[refused] += 1
                    i += length
                    continue
                else:
                    try:
                        msg = self._mav.decode(buf[i:i + length])
                    except mavlink.MAVError:
                        reason = "bad_crc"
            if reason is not None:
                if self._pending is None:
                    self._pending = reason
                    self._pending_end = i + length
                i += 1
                continue
            if self._pending is not None:
                self._settle("truncated")
            out.append(msg)
            i += length
        del buf[:i]
        self._pending_end -= i
        return out


class _TxBuffer(bytearray):
    """The `file` pymavlink's encoders write packed frames to."""

    def write(self, data: bytes) -> None:
        self.extend(data)


class Channel:
    """A MAVLink link on one serial port (SRn_* stream rates for n = `index`)."""

    def __init__(self, index: int, port: SerialPort, sysid: int) -> None:
        self.index = index
        self.port = port
        self.stats = ChannelStats()
        self._tx = _TxBuffer()
        self.mav = mavlink.MAVLink(self._tx, sysid, COMPONENT_ID)
        self._mav_all = mavlink_all.MAVLink(self._tx, sysid, COMPONENT_ID)
        # One signing state for both encoders (the classes differ by module only).
        self._mav_all.signing = self.mav.signing  # type: ignore[assignment]
        # Decodes without a key: signatures are checked by the parser, by reason.
        self._parser = FrameParser(mavlink.MAVLink(None, sysid, COMPONENT_ID), self.stats.dropped)
        self._sent_before_flush = 0

    @property
    def sysid(self) -> int:
        return int(self.mav.srcSystem)

    @sysid.setter
    def sysid(self, value: int) -> None:
        self.mav.srcSystem = value
        self._mav_all.srcSystem = value

    def set_signing(self, signing: Signing | None) -> None:
        """Sign what is sent and accept only signed input (`signing`), or neither (None)."""
        state = self.mav.signing
        self._parser.signing = signing
        if signing is None:
            state.secret_key = None
            state.sign_outgoing = False
            return
        state.secret_key = signing.key
        state.link_id = self.index
        state.timestamp = max(state.timestamp, signing.timestamp)
        state.sign_outgoing = True

    def signing_timestamp(self, at_least: int) -> int:
        """Raise the signing timestamp to `at_least`; the timestamp it signs with next."""
        state = self.mav.signing
        if state.timestamp < at_least:
            state.timestamp = at_least
        return int(state.timestamp)

    def receive(self) -> list[mavlink.MAVLink_message]:
        """Messages that arrived since the last call."""
        data = self.port.read()
        if not data:
            return []
        msgs = self._parser.feed(data)
        self.stats.rx_frames += len(msgs)
        return msgs

    def send(self, msg: mavlink.MAVLink_message) -> None:
        """Pack an `ardupilotmega` message into the outgoing buffer."""
        self.mav.send(msg)

    def send_all_dialect(self, msg: mavlink_all.MAVLink_message) -> None:
        """Pack a message of the `all` dialect, continuing this channel's sequence."""
        self._mav_all.seq = self.mav.seq
        self._mav_all.send(msg)
        self.mav.seq = self._mav_all.seq
        self.mav.total_packets_sent += 1

    @property
    def all_dialect(self) -> mavlink_all.MAVLink:
        """Encoder of the `all` dialect (build messages with its ``*_encode``)."""
        return self._mav_all

    def tx_room(self) -> int:
        """Bytes the port can still take after what this channel has buffered."""
        return port_tx_space(self.port) - len(self._tx)

    def flush(self) -> None:
        """Hand the buffered frames to the port; count what it refused."""
        frames = self.mav.total_packets_sent - self._sent_before_flush
        self._sent_before_flush = self.mav.total_packets_sent
        if not self._tx:
            return
        data = bytes(self._tx)
        self._tx.clear()
        if self.port.write(data) >= len(data):
            self.stats.tx_frames += frames
        else:
            self.stats.tx_dropped += frames
