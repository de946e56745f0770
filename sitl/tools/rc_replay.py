"""Replay an RC command file into a running vehicle over MAVLink RC_CHANNELS_OVERRIDE.

The file (CSV or ``.tlog``, SPEC section 9) is replayed on the VEHICLE's clock,
read from the ``time_boot_ms`` of its messages (SYSTEM_TIME is asked for at
50 Hz): time 0 of the file is the vehicle's time when the replay starts, or
its boot with ``--from-boot`` (rows already past are skipped to the state
they left). The override is re-sent every 0.1 simulated s so it never
expires (RC_OVERRIDE_TIME), and a HEARTBEAT goes out every simulated second,
so the replay stays in step at any ``--speedup``. Only the channels the file
sets are overridden. A progress bar goes to stderr when it is a terminal.

Exit codes: 0 done; 1 connection failure or timeout; 2 bad arguments or a
bad file (``file:line: reason`` on stderr); 130 interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from sitl.rcfile import NUM_CHANNELS, RcFileError, RcScript, load_rc_file
from sitl.vehicle_handle import SitlError, Vehicle

CLOCK_HZ = 50.0
RESEND_PERIOD_S = 0.1
PROGRESS_PERIOD_S = 0.2
BAR_WIDTH = 30


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", help="RC command file (CSV) or .tlog")
    parser.add_argument("--connect", required=True, metavar="URL",
                        help="pymavlink URL of the vehicle: tcp:127.0.0.1:5760, udpin:127.0.0.1:14550")
    parser.add_argument("--from-boot", action="store_true",
                        help="file time is the vehicle's time since boot (default: since the replay started)")
    parser.add_argument("--release", action="store_true",
                        help="give the channels back to the receiver at the end (override 0)")
    parser.add_argument("--timeout", type=float, default=10.0, metavar="S",
                        help="wall-clock seconds to wait for the vehicle, and for its telemetry (default 10)")
    return parser.parse_args(argv)


class Progress:
    """``[#####.....]  12.3/40.0 s`` on stderr, rewritten in place, if stderr is a terminal."""

    def __init__(self, total_s: float) -> None:
        self.total_s = total_s
        self.enabled = sys.stderr.isatty()
        self._next_wall = 0.0

    def show(self, t_s: float, force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if not force and now < self._next_wall:
            return
        self._next_wall = now + PROGRESS_PERIOD_S
        frac = 1.0 if self.total_s <= 0 else min(1.0, max(0.0, t_s / self.total_s))
        filled = int(round(frac * BAR_WIDTH))
        sys.stderr.write(f"\r[{'#' * filled}{'.' * (BAR_WIDTH - filled)}] {t_s:7.1f}/{self.total_s:.1f} s")
        sys.stderr.flush()

    def done(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def overrides(channels: list[int]) -> dict[int, int]:
    """The channels the file has set so far (0 = not yet set: left to the receiver)."""
    return {i + 1: pwm for i, pwm in enumerate(channels[:NUM_CHANNELS]) if pwm}


def replay(vehicle: Vehicle, script: RcScript, from_boot: bool, stall_timeout_s: float,
           interrupted: threading.Event) -> None:
    """Send the file's channels as the vehicle's clock passes each row; returns after the last row.

    Ctrl-C (``interrupted``) is acted on between two ticks of the clock, where
    no lock of the vehicle handle is held, as KeyboardInterrupt.
    """
    progress = Progress(script.duration_s)
    start_elapsed = vehicle.elapsed_s()
    boot_offset_s = vehicle.sim_time_s() - start_elapsed  # elapsed -> time since boot
    sent: dict[int, int] = {}
    for elapsed in vehicle.clock_ticks(stall_timeout_s):
        if interrupted.is_set():
            raise KeyboardInterrupt
        t_s = elapsed + boot_offset_s if from_boot else elapsed - start_elapsed
        wanted = overrides(script.channels_at(t_s))
        if wanted != sent:
            vehicle.set_rc_from_map(wanted)
            sent = wanted
        progress.show(t_s)
        if t_s >= script.duration_s:
            progress.show(t_s, force=True)
            progress.done()
            return


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        script = load_rc_file(args.file)
    except RcFileError as exc:
        print(f"rc_replay: error: {exc}", file=sys.stderr)
        return 2
    interrupted = threading.Event()
    vehicle = None
    try:
        vehicle = Vehicle(args.connect, connect_timeout_s=args.timeout, clock_hz=CLOCK_HZ)
        # From here Ctrl-C sets a flag: an exception raised at any instruction could
        # leave a lock of the vehicle handle held, and the release would wait forever.
        if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:  # ignored, it stays so
            signal.signal(signal.SIGINT, lambda _sig, _frame: interrupted.set())
        vehicle.rc_resend_period_s = RESEND_PERIOD_S
        print(f"rc_replay: vehicle {vehicle.target_system} at t={vehicle.sim_time_s():.2f} s, "
              f"{len(script)} rows over {script.duration_s:g} s", file=sys.stderr)
        replay(vehicle, script, args.from_boot, args.timeout, interrupted)
        if args.release:
            vehicle.release_rc()
        print("rc_replay: done", file=sys.stderr)
        return 0
    except KeyboardInterrupt:
        if vehicle is not None and args.release:
            vehicle.release_rc()
        print("\nrc_replay: interrupted", file=sys.stderr)
        return 130
    except (SitlError, TimeoutError, OSError) as exc:
        print(f"rc_replay: error: {exc}", file=sys.stderr)
        return 1
    finally:
        if vehicle is not None:
            vehicle.close()


if __name__ == "__main__":
    sys.exit(main())
