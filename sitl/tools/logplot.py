"""Plot a HyTAQ DataFlash log: speed, pitch, altitude, power and mode over time.

    hytaq-logplot logs/00000001.BIN --out flight.png    # python tools/logplot.py in a checkout

Speed is GRND target vs measured (or the SIM truth), pitch GRND target vs
actual in the paper's theta (and ATT's aviation pitch), altitude CTUN target
vs estimate and SIM truth (-PD), power PWR (or BAT Volt*Curr), and the mode
from MODE as a step trace.  Time is TimeUS in seconds since boot.  Renders
headless with matplotlib's Agg backend.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)
from pymavlink import DFReader  # noqa: E402

from hytaq_fw.modes import MODE_NAMES  # noqa: E402

# (message, fields) read from the log; every field becomes a time series.
_WANTED = {
    "GRND": ("TSpd", "Spd", "TPit", "Pit"),
    "SIM": ("VN", "VE", "PD"),
    "ATT": ("Pitch",),
    "CTUN": ("DAlt", "Alt"),
    "BAT": ("Volt", "Curr"),
    "PWR": ("Pwr",),
    "MODE": ("ModeNum",),
}


def read_series(path: Path) -> dict[str, tuple[list[float], list[float]]]:
    """``"MSG.Field" -> (times_s, values)`` for the fields this plot uses."""
    series: dict[str, tuple[list[float], list[float]]] = defaultdict(lambda: ([], []))
    log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    try:
        while True:
            m = log.recv_match(type=list(_WANTED))
            if m is None:
                break
            name = m.get_type()
            t_s = m.TimeUS * 1e-6
            for field in _WANTED[name]:
                times, values = series[f"{name}.{field}"]
                times.append(t_s)
                values.append(float(getattr(m, field)))
    finally:
        log.close()
    return dict(series)


def _plot(ax, series, key: str, label: str, **style) -> bool:
    if key not in series:
        return False
    ax.plot(*series[key], label=label, linewidth=1.0, **style)
    return True


def plot_log(path: Path, out: Path) -> None:
    """Write the five-panel figure of the log at ``path`` to ``out`` (PNG)."""
    s = read_series(path)
    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(10, 11))
    ax_spd, ax_pit, ax_alt, ax_pwr, ax_mode = axes

    _plot(ax_spd, s, "GRND.TSpd", "target (GRND.TSpd)", linestyle="--")
    _plot(ax_spd, s, "GRND.Spd", "measured (GRND.Spd)")
    if "SIM.VN" in s:
        t, vn = s["SIM.VN"]
        ve = s["SIM.VE"][1]
        ax_spd.plot(t, [math.hypot(a, b) for a, b in zip(vn, ve)],
                    label="truth (SIM ground speed)", linewidth=0.8, alpha=0.7)
    ax_spd.set_ylabel("speed (m/s)")

    _plot(ax_pit, s, "GRND.TPit", "target theta (GRND.TPit)", linestyle="--")
    _plot(ax_pit, s, "GRND.Pit", "theta (GRND.Pit)")
    if "ATT.Pitch" in s:
        t, pitch = s["ATT.Pitch"]
        ax_pit.plot(t, [-p for p in pitch], label="-ATT.Pitch (= theta)",
                    linewidth=0.8, alpha=0.7)
    ax_pit.set_ylabel("pitch theta (deg)")

    _plot(ax_alt, s, "CTUN.DAlt", "target (CTUN.DAlt)", linestyle="--")
    _plot(ax_alt, s, "CTUN.Alt", "estimate (CTUN.Alt)")
    if "SIM.PD" in s:
        t, pd = s["SIM.PD"]
        ax_alt.plot(t, [-d for d in pd], label="truth (-SIM.PD)", linewidth=0.8, alpha=0.7)
    ax_alt.set_ylabel("altitude (m)")

    if not _plot(ax_pwr, s, "PWR.Pwr", "electrical (PWR.Pwr)") and "BAT.Volt" in s:
        t, volt = s["BAT.Volt"]
        curr = s["BAT.Curr"][1]
        ax_pwr.plot(t, [v * i for v, i in zip(volt, curr)], label="BAT.Volt x BAT.Curr",
                    linewidth=1.0)
    ax_pwr.set_ylabel("power (W)")

    if "MODE.ModeNum" in s:
        t, modes = s["MODE.ModeNum"]
        t_end = max((ts[-1] for ts, _ in s.values() if ts), default=t[-1])
        ax_mode.step(t + [t_end], modes + [modes[-1]], where="post", linewidth=1.2)
        ticks = sorted(set(modes))
        ax_mode.set_yticks(ticks, labels=[f"{MODE_NAMES.get(int(n), '?')} ({int(n)})"
                                          for n in ticks])
    ax_mode.set_ylabel("mode")
    ax_mode.set_xlabel("time since boot (s)")

    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(loc="upper right", fontsize=8)
    fig.suptitle(path.name)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="DataFlash .BIN log")
    parser.add_argument("--out", type=Path, required=True, help="output PNG file")
    args = parser.parse_args(argv)
    if not args.log.is_file():
        print(f"{args.log}: no such log file", file=sys.stderr)
        return 2
    plot_log(args.log, args.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
