"""Decode the HyTAQ's XBee sensor records to CSV.

Listens on the station radio's serial interface (a device path, or any
pyserial URL such as ``socket://127.0.0.1:5762``) in Digi API mode 1 or 2,
takes the Receive Packets of either firmware (0x80 for 802.15.4, 0x90 for
ZigBee), checks each record's CRC and prints one CSV row per good record,
with a header row. Bad records, dropped frames and records missing from the
sequence (dropped by a full link or lost on the air) are counted on stderr.

Exit codes: 0 done (``--count`` reached, end of stream or Ctrl-C); 2 the port
cannot be opened or shows no valid API frame within ``--timeout`` seconds.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time

import serial

from hytaq_fw.xbee_record import FIELDS, RecordError, unpack_record
from sitl.radio.api_frames import FrameParser, rx_payload


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("port", help="device path or pyserial URL (socket://HOST:PORT)")
    parser.add_argument("--api", type=int, choices=(1, 2), default=2,
                        help="API mode of the radio: 1, or 2 with escaping (default 2)")
    parser.add_argument("--baud", type=int, default=57600, help="serial rate (default 57600)")
    parser.add_argument("--count", type=int, default=0,
                        help="stop after N good records (default: run until stopped)")
    parser.add_argument("--timeout", type=float, default=5.0,
                        help="give up after S seconds without a valid API frame (default 5)")
    return parser.parse_args(argv)


class Monitor:
    """Frames in, CSV rows out; keeps the counts for the summary."""

    def __init__(self, escaped: bool, out, count: int = 0) -> None:
        self.parser = FrameParser(escaped=escaped)
        self.count = count
        self.writer = csv.writer(out, lineterminator="\n")
        self.out = out
        self.records = 0
        self.bad_records = 0
        self.missed_records = 0
        self._last_seq: int | None = None
        self.writer.writerow(FIELDS)

    @property
    def done(self) -> bool:
        """The requested number of records has been printed."""
        return 0 < self.count <= self.records

    def feed(self, data: bytes, now_s: float) -> None:
        """Parse received bytes and print the good records (up to the count)."""
        frames = self.parser.feed(data, now_s) if data else self.parser.expire(now_s)
        for frame in frames:
            if self.done:
                break
            rx = rx_payload(frame)
            if rx is None:
                continue  # modem status, AT response...: valid, but not a record
            try:
                record = unpack_record(rx[1])
            except RecordError as exc:
                self.bad_records += 1
                print(f"xbee_monitor: bad record from {rx[0]:016X}: {exc}", file=sys.stderr)
                continue
            self.records += 1
            # The vehicle numbers its records: a gap is what the link dropped or lost.
            if self._last_seq is not None:
                self.missed_records += (record["seq"] - self._last_seq - 1) % 0x10000
            self._last_seq = record["seq"]
            self.writer.writerow(record.values())
        if frames:
            self.out.flush()

    def summary(self) -> str:
        drops = {k: v for k, v in self.parser.drops.items() if v}
        return (f"xbee_monitor: {self.records} records, {self.missed_records} missed (sequence gaps), "
                f"{self.bad_records} bad records, "
                f"dropped input {drops or 'none'}")


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        port = serial.serial_for_url(args.port, baudrate=args.baud, timeout=0.1)
    except (serial.SerialException, ValueError, OSError) as exc:
        print(f"xbee_monitor: cannot open {args.port}: {exc}", file=sys.stderr)
        return 2
    monitor = Monitor(args.api == 2, sys.stdout, args.count)
    start_s = time.monotonic()
    code = 0
    try:
        while not monitor.done:
            try:
                data = port.read(4096)
            except serial.SerialException as exc:
                print(f"xbee_monitor: {args.port}: {exc}", file=sys.stderr)
                break
            now_s = time.monotonic()
            monitor.feed(data, now_s)
            if monitor.parser.frames_ok == 0 and now_s - start_s > args.timeout:
                print(f"xbee_monitor: {args.port}: no XBee API frame in {args.timeout:g} s "
                      f"(not an XBee in API mode {args.api}?)", file=sys.stderr)
                code = 2
                break
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): stop quietly.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    finally:
        port.close()
    print(monitor.summary(), file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())
