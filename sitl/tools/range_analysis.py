"""The paper's range analysis (eqs. 27-39) on the plant model file.

    hytaq-range                 # Table I, model next to paper
    hytaq-range --json          # one JSON object
    hytaq-range --plot DIR      # Figs. 7, 8 and 13 as PNG
    hytaq-range --model FILE    # another plant model file

(``python tools/range_analysis.py`` in a checkout.)

Errors are the model's relative to the paper's experimental Table I; the
model file's constants are fitted, not tuned to any single row.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sitl import range_model as rm
from sitl.plant.model import PlantModel

# Table I of the paper: (name, C_rr, optimal pitch deg, speed m/s, range km, time min).
PAPER_TABLE = (
    ("flight", None, 24.0, 10.7, 3.6, 5.5),
    ("linoleum", 0.015, 90.0, 3.0, 9.0, 50.0),
    ("carpet", 0.030, 90.0, 3.0, 8.5, 47.0),
    ("turf", 0.090, 85.0, 4.0, 5.2, 22.0),
)
PAPER_HOVER_POWER_W = 110.0
RATIO_SPEED_MPS = 3.0
KEYS = ("theta_deg", "speed_mps", "range_km", "time_min")


def _row(name: str, crr: float | None, point: rm.OperatingPoint) -> dict:
    return {"name": name, "crr": crr, "theta_deg": point.theta_deg, "speed_mps": point.speed_mps,
            "range_km": point.range_km, "time_min": point.time_min}


def analyse(model: PlantModel) -> dict:
    """Table I, hover power, range ratios at 3 m/s and crossover speeds."""
    rows = []
    for name, crr, theta, speed, rng, minutes in PAPER_TABLE:
        point = rm.flight_optimum(model) if crr is None else rm.ground_optimum(model, crr)
        row = _row(name, crr, point)
        row["paper"] = {"name": name, "crr": crr, "theta_deg": theta, "speed_mps": speed,
                        "range_km": rng, "time_min": minutes}
        rows.append(row)
    surfaces = [(name, crr) for name, crr, *_ in PAPER_TABLE if crr is not None]
    return {
        "rows": rows,
        "hover_power_w": rm.hover_power_w(model),
        "ratio_at_3mps": {name: rm.range_ratio(model, crr, RATIO_SPEED_MPS) for name, crr in surfaces},
        "crossover_mps": {name: rm.crossover_speed_mps(model, crr) for name, crr in surfaces},
    }


def _rel(model_value: float, paper_value: float) -> str:
    return f"{100.0 * (model_value - paper_value) / paper_value:+6.1f}%"


def render_table(result: dict, model: PlantModel) -> str:
    """Table I side by side with the paper, with relative errors."""
    lines = [f"HyTAQ range model (eqs. 27-39), model file {model.source}",
             f"E = {model.battery.usable_energy_j / 1000.0:.1f} kJ usable battery energy", "",
             "Table I: model / paper (error: pitch in degrees, the rest relative)",
             f"{'row':9s} {'Crr':>6s}  {'pitch deg':>22s}  {'speed m/s':>22s}  {'range km':>22s}  {'time min':>22s}"]
    for row in result["rows"]:
        paper = row["paper"]
        crr = "-" if row["crr"] is None else f"{row['crr']:.3f}"
        cells = [f"{row[k]:6.2f} / {paper[k]:5.1f} "
                 + (f"{row[k] - paper[k]:+5.1f}deg" if k == "theta_deg" else _rel(row[k], paper[k]))
                 for k in KEYS]
        lines.append(f"{row['name']:9s} {crr:>6s}  " + "  ".join(cells))
    hover = result["hover_power_w"]
    lines += ["", f"hover power: {hover:.1f} W (paper about {PAPER_HOVER_POWER_W:.0f} W, "
                  f"{_rel(hover, PAPER_HOVER_POWER_W).strip()})",
              f"terrestrial / aerial range at {RATIO_SPEED_MPS:.0f} m/s (paper: > 4 on linoleum, > 3 on turf):"]
    lines += [f"  {name:9s} {ratio:5.2f}" for name, ratio in result["ratio_at_3mps"].items()]
    lines.append("flying goes further than rolling above (paper: about 8 m/s):")
    lines += [f"  {name:9s} {speed:5.2f} m/s" for name, speed in result["crossover_mps"].items()]
    return "\n".join(lines)


def write_plots(model: PlantModel, directory: Path) -> list[Path]:
    """Figures like the paper's Figs. 7, 8 and 13; returns the PNG paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    directory.mkdir(parents=True, exist_ok=True)
    surfaces = [(name, crr) for name, crr, *_ in PAPER_TABLE if crr is not None]
    paths = []

    speeds = np.linspace(1.0, 10.5, 60)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, crr in surfaces:
        ax.plot(speeds, [rm.range_ratio(model, crr, v) for v in speeds], label=f"{name} (Crr {crr})")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_xlabel("speed (m/s)")
    ax.set_ylabel("terrestrial / aerial range")
    ax.set_yscale("log")
    ax.set_title("Terrestrial to aerial range (Fig. 7)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    paths.append(directory / "fig7_range_ratio.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    crrs = np.linspace(0.005, 0.12, 24)
    optima = [rm.ground_optimum(model, c) for c in crrs]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(crrs, [o.theta_deg for o in optima], "b-")
    ax.set_xlabel("rolling resistance coefficient Crr")
    ax.set_ylabel("optimal pitch (deg)", color="b")
    ax2 = ax.twinx()
    ax2.plot(crrs, [o.speed_mps for o in optima], "r--")
    ax2.set_ylabel("optimal speed (m/s)", color="r")
    ax.set_title("Range-optimal pitch and speed (Fig. 8)")
    ax.grid(True, alpha=0.3)
    paths.append(directory / "fig8_optimum_vs_crr.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    flight_speeds = np.linspace(0.5, 11.5, 60)
    ax.plot(flight_speeds, [rm.flight_point(model, rm.flight_theta_for_speed(model, v)).power_w
                            for v in flight_speeds], "k-", label="flight")
    ground_speeds = np.linspace(1.0, 10.5, 60)
    for name, crr in surfaces:
        ax.plot(ground_speeds, [rm.ground_best_at_speed(model, crr, v).power_w for v in ground_speeds],
                label=f"rolling, {name}")
    ax.set_xlabel("speed (m/s)")
    ax.set_ylabel("electrical power (W)")
    ax.set_title("Power in flight and on the ground (Fig. 13)")
    ax.grid(True, alpha=0.3)
    ax.legend()
    paths.append(directory / "fig13_power.png")
    fig.tight_layout()
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--plot", type=Path, metavar="DIR", help="write Figs. 7, 8 and 13 as PNG files into DIR")
    parser.add_argument("--model", type=Path, metavar="FILE", help="plant model file (default params/hytaq_model.json)")
    args = parser.parse_args(argv)
    try:
        model = PlantModel.load(args.model)
    except (OSError, ValueError) as exc:
        print(f"range_analysis: {exc}", file=sys.stderr)
        return 2
    result = analyse(model)
    if args.json:
        print(json.dumps(result))
    else:
        print(render_table(result, model))
    if args.plot is not None:
        for path in write_plots(model, args.plot):
            print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
