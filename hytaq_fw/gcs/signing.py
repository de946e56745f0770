"""MAVLink 2 signing as ArduPilot does it (SPEC §18).

One secret key for every channel. Outgoing frames are signed by pymavlink's
encoders (each channel's `MAVLinkSigning`, link id = channel number);
incoming frames are checked here, before they are decoded, so that each
refusal is counted by its reason: ``unsigned``, ``bad_signature`` (the
SHA-256 signature does not match the key) or ``replayed`` (a timestamp not
newer than the last one of its stream, or, for a stream not seen yet, more
than `NEW_STREAM_WINDOW` behind the vehicle's own). The signature is checked
first, so a forged frame cannot move a stream's timestamp. A stream is
(system id, component id, link id) of the sender; the table is shared by
the channels, so a frame heard on one link cannot be replayed on another.
Unlike ArduPilot, which takes anything on its USB port (channel 0), channel
0 here, the TCP server any local process can reach, requires signatures too.

The timestamp is in 10 us units since 2015-01-01. There is no wall clock
on board, so the vehicle's timestamp is the stored one, plus `BOOT_MARGIN`
at each boot, plus simulated time since boot, and never less than any
timestamp it accepted or sent: deterministic, and monotonic across restarts
because it is saved whenever it has advanced `SAVE_STEP` past the stored one
(and at shutdown). The margin is the save step plus the new-stream window,
so a frame accepted before a restart (even a kill -9) is refused after it.

The key lives in ``STATE_DIR/signing.key`` (mode 0600, written atomically):

    # MAVLink 2 signing key of this vehicle: keep it secret
    key <64 hex digits>
    timestamp <integer>

An all-zero key means signing off.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hytaq_fw.atomic_file import write_atomically
from hytaq_fw.mavlink_framing import IFLAG_SIGNED, STX_V2

KEY_BYTES = 32
KEY_FILE = "signing.key"
#: Timestamp units per second (10 us).
TICKS_PER_S = 100_000
#: Timestamps are 48-bit (six bytes of the signature block).
TIMESTAMP_LIMIT = 1 << 48
#: How far behind the vehicle's timestamp a new stream may start (MAVLink's one minute).
NEW_STREAM_WINDOW = 60 * TICKS_PER_S
#: The stored timestamp is rewritten whenever the live one is this far ahead of it.
SAVE_STEP = 30 * TICKS_PER_S
#: Added to the stored timestamp at boot: covers what was not saved, then the window.
BOOT_MARGIN = SAVE_STEP + NEW_STREAM_WINDOW
#: Streams remembered; beyond that the one with the oldest timestamp is forgotten
#: (only a sender with the key can start a stream).
MAX_STREAMS = 64
#: Messages accepted without a valid signature (ArduPilot: a radio's own status).
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS})
SIGNING_DROP_REASONS = ("unsigned", "bad_signature", "replayed")
_SIGNATURE_BYTES = 6
_TAIL_BYTES = 13  # link id (1), timestamp (6), signature (6)
_HEADER = "# MAVLink 2 signing key of this vehicle: keep it secret\n"
_PASSPHRASE_MAX_BYTES = 4096


class SigningKeyError(Exception):
    """A key file that cannot be used: `path`, `line` (0: the whole file) and why."""

    def __init__(self, path: Path, line: int, reason: str) -> None:
        super().__init__(f"{path}:{line}: {reason}")
        self.path = path
        self.line = line
        self.reason = reason


def key_is_zero(key: bytes) -> bool:
    """An all-zero key: signing off."""
    return not any(key)


def passphrase_key(passphrase: str) -> bytes:
    """The key MAVProxy's ``signing setup PASSPHRASE`` makes: SHA-256 of the ASCII text."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def read_key_file(path: Path) -> bytes:
    """The key in a ``--signing-key`` file; raises `SigningKeyError`.

    32 bytes that are not all printable text are the key itself; otherwise
    the file is ASCII text, trimmed of surrounding white space: 64 hex
    digits are the key, anything else a passphrase hashed as MAVProxy does.
    """
    try:
        with open(path, "rb") as f:
            data = f.read(_PASSPHRASE_MAX_BYTES + 1)
    except OSError as err:
        raise SigningKeyError(path, 0, f"cannot read: {err.strerror or err}") from None
    if len(data) > _PASSPHRASE_MAX_BYTES:
        raise SigningKeyError(path, 0, f"too long for a key (more than {_PASSPHRASE_MAX_BYTES} bytes)")
    if len(data) == KEY_BYTES and not all(32 <= b < 127 or b in b"\t\r\n" for b in data):
        return data
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(path, 1, "neither 32 raw bytes nor ASCII text "
                              "(64 hex digits or a passphrase)") from None
    if not text:
        raise SigningKeyError(path, 1, "empty: expected 32 raw bytes, 64 hex digits or a passphrase")
    if "\n" in text:
        raise SigningKeyError(path, 2, "a passphrase is one line")
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    return passphrase_key(text)


@dataclass(slots=True)
class StoredKey:
    """What ``signing.key`` holds."""

    key: bytes
    timestamp: int


class SigningStore:
    """``STATE_DIR/signing.key``: read at boot, written atomically (0600)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._at_boot: StoredKey | SigningKeyError | None = None
        self._read_at_boot = False

    def read_at_boot(self) -> StoredKey | SigningKeyError | None:
        """`load`'s result (or its error), read once: the vehicle reads the key
        first at a boot, with the descriptor the parameter store's reserve
        has just freed, before that store takes its reserve back."""
        if not self._read_at_boot:
            self._read_at_boot = True
            try:
                self._at_boot = self.load()
            except SigningKeyError as err:
                self._at_boot = err
        return self._at_boot

    def load(self) -> StoredKey | None:
        """The stored key, None if there is none; raises `SigningKeyError` for a bad file.

        Temporary files a crash left behind are removed first. Whether there
        is a key is asked without a file descriptor, so that a process out
        of them still knows it has one.
        """
        try:
            for leftover in self.path.parent.glob(f".{self.path.name}.*.tmp"):
                leftover.unlink()
        except OSError:
            pass  # a read-only directory, or no descriptor: the store itself is whole
        if not self.path.exists():
            return None
        try:
            text = self.path.read_text(encoding="ascii")
        except (OSError, UnicodeDecodeError) as err:
            reason = err.strerror if isinstance(err, OSError) else "not ASCII text"
            raise SigningKeyError(self.path, 0, f"cannot read: {reason or err}") from None
        fields: dict[str, tuple[str, int]] = {}
        for number, line in enumerate(text.splitlines(), start=1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            name, _, value = line.partition(" ")
            if name not in ("key", "timestamp") or name in fields:
                raise SigningKeyError(self.path, number, f"unexpected line {line[:40]!r}")
            fields[name] = (value.strip(), number)
        if "key" not in fields or "timestamp" not in fields:
            raise SigningKeyError(self.path, 0, "expected a 'key' and a 'timestamp' line")
        key_text, key_line = fields["key"]
        ts_text, ts_line = fields["timestamp"]
        try:
            key = bytes.fromhex(key_text)
        except ValueError:
            key = b""
        if len(key) != KEY_BYTES:
            raise SigningKeyError(self.path, key_line, "key: expected 64 hex digits")
        if not ts_text.isdigit() or int(ts_text) >= TIMESTAMP_LIMIT:
            raise SigningKeyError(self.path, ts_line, "timestamp: expected an integer 0 .. 2^48-1")
        return StoredKey(key, int(ts_text))

    def save(self, stored: StoredKey) -> None:
        """Write the store atomically (temporary file, fsync, rename); raises OSError."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        text = f"{_HEADER}key {stored.key.hex()}\ntimestamp {stored.timestamp}\n"
        write_atomically(self.path, text, 0o600, encoding="ascii")


class Signing:
    """The key, the vehicle's timestamp and the streams heard: one for all channels."""

    __slots__ = ("key", "timestamp", "_keyed_hash", "_epoch", "_streams")

    def __init__(self, key: bytes, timestamp: int, now_us: int = 0) -> None:
        self.key = key
        self._keyed_hash = hashlib.sha256(key)
        #: The timestamp signed with next (10 us units since 2015-01-01).
        self.timestamp = timestamp
        self._epoch = timestamp - now_us // 10  # the timestamp at boot, as simulated time counts
        self._streams: dict[tuple[int, int, int], int] = {}

    def advance(self, now_us: int) -> int:
        """The timestamp at `now_us` of simulated time since boot (never going back)."""
        ts = self._epoch + now_us // 10
        if ts > self.timestamp:
            self.timestamp = ts
        return self.timestamp

    def check(self, buf: bytes | bytearray, start: int, length: int) -> str | None:
        """Why the checksum-valid frame at `start` is refused (a drop reason), or None."""
        v2 = buf[start] == STX_V2
        msg_id = buf[start + 7] | buf[start + 8] << 8 | buf[start + 9] << 16 if v2 else buf[start + 5]
        if not v2 or not buf[start + 2] & IFLAG_SIGNED:
            return None if msg_id in UNSIGNED_ALLOWED else "unsigned"
        end = start + length
        tail = end - _TAIL_BYTES
        h = self._keyed_hash.copy()
        h.update(buf[start:end - _SIGNATURE_BYTES])
        if h.digest()[:_SIGNATURE_BYTES] != buf[end - _SIGNATURE_BYTES:end]:
            return None if msg_id in UNSIGNED_ALLOWED else "bad_signature"
        stamp = int.from_bytes(buf[tail + 1:tail + 7], "little")
        stream = (buf[start + 5], buf[start + 6], buf[tail])
        streams = self._streams
        last = streams.get(stream)
        if last is None:
            if stamp + NEW_STREAM_WINDOW < self.timestamp:
                return "replayed"
            if len(streams) >= MAX_STREAMS:
                del streams[min(streams, key=streams.__getitem__)]
        elif stamp <= last:
            return "replayed"
        streams[stream] = stamp
        if stamp > self.timestamp:
            self.timestamp = stamp
        return None


class SignedLink(Protocol):
    """A channel that can sign (`hytaq_fw.gcs.channel.Channel`)."""

    def set_signing(self, signing: Signing | None) -> None: ...

    def signing_timestamp(self, at_least: int) -> int: ...


class SigningKeeper:
    """The key's life on the vehicle: loaded at boot, replaced by SETUP_SIGNING,
    its timestamp saved as it advances. Methods that may fail to store
    return a text for the ground station (STATUSTEXT), else None.
    """

    def __init__(self, store: SigningStore | None, links: Sequence[SignedLink]) -> None:
        self.store = store
        self.links = links
        self.signing: Signing | None = None
        #: Why the stored key could not be read at boot, or None.
        self.boot_error: str | None = None
        self._saved = 0  # the stored timestamp
        self._next_save = 0
        stored = None if store is None else store.read_at_boot()
        if isinstance(stored, SigningKeyError):
            # A key is there but cannot be read: the vehicle stays locked (a key
            # nobody has) rather than start open; --signing-key replaces it.
            self.boot_error = f"{stored}; all input refused"
            self._enable(Signing(os.urandom(KEY_BYTES), 0))
            stored = None
        if stored is not None:
            self._saved = stored.timestamp
            if not key_is_zero(stored.key):
                self._enable(Signing(stored.key, stored.timestamp + BOOT_MARGIN))

    def _enable(self, signing: Signing | None) -> None:
        self.signing = signing
        for link in self.links:
            link.set_signing(signing)
        if signing is not None:
            self._next_save = self._saved + SAVE_STEP

    def tick(self, now_us: int) -> None:
        """Before the channels' input: the timestamp follows simulated time."""
        signing = self.signing
        if signing is not None:
            ts = signing.advance(now_us)
            for link in self.links:
                link.signing_timestamp(ts)

    def after_send(self) -> str | None:
        """After the channels' output: note the timestamps used; save when due."""
        signing = self.signing
        if signing is None:
            return None
        ts = max(link.signing_timestamp(signing.timestamp) for link in self.links) if self.links else 0
        if ts > signing.timestamp:
            signing.timestamp = ts
        if signing.timestamp < self._next_save:
            return None
        return self._save(signing.key, signing.timestamp)

    def setup(self, key: bytes, initial_timestamp: int, now_us: int) -> str:
        """SETUP_SIGNING: a new key (all zero: signing off) from `initial_timestamp`
        on, never going back. Returns the text for the ground station (a
        timestamp that a store could not hold is refused)."""
        if not 0 <= initial_timestamp < TIMESTAMP_LIMIT - BOOT_MARGIN:
            return "Signing setup refused: timestamp over 48 bits"
        live = self._saved if self.signing is None else self.signing.timestamp
        ts = max(initial_timestamp, live)
        off = key_is_zero(key)
        self._enable(None if off else Signing(key, ts, now_us))
        error = self._save(key, ts)
        if error is not None:
            return error
        return "Signing off" if off else "Signing key set"

    def close(self) -> str | None:
        """At shutdown: store the last timestamp."""
        signing = self.signing
        if signing is None or signing.timestamp == self._saved:
            return None
        return self._save(signing.key, signing.timestamp)

    def _save(self, key: bytes, timestamp: int) -> str | None:
        if self.store is None:
            self._saved = timestamp
            self._next_save = timestamp + SAVE_STEP
            return None
        try:
            self.store.save(StoredKey(key, timestamp))
        except OSError as err:
            self._next_save = timestamp + SAVE_STEP
            return f"Signing key not stored: {err.strerror or err}"
        self._saved = timestamp
        self._next_save = timestamp + SAVE_STEP
        return None
