"""Pictures of a run: one self-contained HTML page from a HyTAQ DataFlash log.

    hytaq-report logs/00000001.BIN [--world world.json] --out run.html   # tools/report.py in a checkout

The page (Plotly, its JavaScript inlined: it opens without a network) shows
the path over the world from above -- flown, rolled and standing legs told
apart by SIM.Gnd and the transition's HYB state, hops marked, the world's
surfaces and boxes drawn when ``--world`` is given -- and time series of
speed, pitch, altitude, f1/f2, battery and energy, and the mode and
transition timeline. The live view of ``hytaq-sitl --web`` (sitl/web.py)
draws the same panels (:data:`PANELS`) from the running vehicle.
"""

from __future__ import annotations

import argparse
import html
import json
import math
import sys
from collections import defaultdict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeGuard

from pymavlink import DFReader

from hytaq_fw.modes import MODE_NAMES
from hytaq_fw.transition import HybridState

if TYPE_CHECKING:
    import plotly.graph_objects as go

# plotly (the `web` extra) is imported by the functions that draw, so that the
# rest (and --help) works without it.

#: Surfaces a world file may name (SPEC section 3's --surface), and the range of a C_rr number.
SURFACE_NAMES = ("linoleum", "carpet", "turf")
CRR_RANGE = (0.0, 0.5)
SURFACE_COLOURS = {"linoleum": "rgba(210,190,140,0.35)", "carpet": "rgba(180,80,80,0.30)",
                   "turf": "rgba(60,160,60,0.30)"}
#: A gap in a message's samples longer than this (s) breaks its line (GRND exists only while rolling).
GAP_S = 0.5
#: HYB states whose ground legs count as rolled.
ROLLING_STATES = (HybridState.ROLLING, HybridState.LEVELLING)
#: The path's three kinds of leg: name in the legend, colour.
LEGS = (("flown", "#1f77b4"), ("rolled", "#d62728"), ("standing", "#7f7f7f"))


@dataclass(frozen=True)
class Line:
    """One trace of a time-series panel: its legend name and the series key (``MSG.Field``)."""

    name: str
    key: str
    dash: str = "solid"
    right: bool = False  # on the panel's second y axis


@dataclass(frozen=True)
class Panel:
    """A time-series figure: its page id, title, y-axis titles and lines."""

    id: str
    title: str
    unit: str
    lines: tuple[Line, ...]
    right_unit: str = ""


#: The time-series panels, in page order; the report reads every key from the log, the live view
#: from the vehicle (sitl/web.py), each where it has it.
PANELS = (
    Panel("speed", "Speed", "m/s", (
        Line("target (GRND.TSpd)", "GRND.TSpd", "dash"), Line("controller (GRND.Spd)", "GRND.Spd"),
        Line("cage encoder (WENC.Spd)", "WENC.Spd"), Line("truth (SIM ground speed)", "SIM.Spd"))),
    Panel("pitch", "Pitch", "deg", (
        Line("target theta (GRND.TPit)", "GRND.TPit", "dash"), Line("theta (GRND.Pit)", "GRND.Pit"),
        Line("desired (ATT.DesPitch)", "ATT.DesPitch", "dot"), Line("estimate (ATT.Pitch)", "ATT.Pitch"),
        Line("truth (SIM.Pitch)", "SIM.Pitch"))),
    Panel("altitude", "Altitude", "m", (
        Line("target (CTUN.DAlt)", "CTUN.DAlt", "dash"), Line("estimate (CTUN.Alt)", "CTUN.Alt"),
        Line("barometer (BARO.Alt)", "BARO.Alt", "dot"), Line("truth (-SIM.PD)", "SIM.Alt"))),
    Panel("thrust", "Rolling thrust f1 / f2", "N", (
        Line("f1, rear pair (GRND.F1)", "GRND.F1"), Line("f2, front pair (GRND.F2)", "GRND.F2"))),
    Panel("battery", "Battery", "V", (
        Line("voltage (BAT.Volt)", "BAT.Volt"), Line("current (BAT.Curr)", "BAT.Curr", right=True)),
        right_unit="A"),
    Panel("energy", "Energy", "Wh", (
        Line("integrated V x I (BAT)", "BAT.Wh"), Line("firmware total (BAT.EnrgTot)", "BAT.EnrgTot", "dash"),
        Line("consumed (BAT.CurrTot)", "BAT.CurrTot", "dot", right=True)), right_unit="mAh"),
)

#: What the report reads from the log: message -> fields.
_FIELDS = {
    "GRND": ("TSpd", "Spd", "TPit", "Pit", "F1", "F2"),
    "WENC": ("Spd",),
    "ATT": ("DesPitch", "Pitch"),
    "CTUN": ("DAlt", "Alt"),
    "BARO": ("Alt",),
    "BAT": ("Volt", "Curr", "CurrTot", "EnrgTot"),
    "SIM": ("PN", "PE", "PD", "VN", "VE", "Pitch", "Gnd"),
    "MODE": ("ModeNum",),
    "HYB": ("State",),
}

Series = dict[str, tuple[list[float], list[float]]]


class ReportError(Exception):
    """A bad input file: one line naming it, exit code 2."""


# ------------------------------------------------------------------ inputs
@dataclass
class Run:
    """What the pictures need of one log."""

    name: str
    series: Series
    hops: list[tuple[float, str]]  # (time s, text) of every "Hop:" message


def read_log(path: Path) -> Run:
    """Read the fields the panels use, plus the derived series (ground speed, altitude, energy)."""
    series: Series = defaultdict(lambda: ([], []))
    hops: list[tuple[float, str]] = []
    try:
        log = DFReader.DFReader_binary(str(path), zero_time_base=True)
    except Exception as exc:  # pymavlink raises whatever its parser meets
        raise ReportError(f"{path}: not a DataFlash log ({exc})") from None
    try:
        while (m := log.recv_match(type=[*_FIELDS, "MSG"])) is not None:
            kind = m.get_type()
            t_s = m.TimeUS * 1e-6
            if kind == "MSG":
                if m.Message.startswith("Hop:"):
                    hops.append((t_s, m.Message))
                continue
            for name in _FIELDS[kind]:
                times, values = series[f"{kind}.{name}"]
                times.append(t_s)
                values.append(float(getattr(m, name)))
    finally:
        log.close()
    if "SIM.PN" not in series and "BAT.Volt" not in series:
        raise ReportError(f"{path}: no SIM or BAT messages: not a log of this vehicle")
    _derive(series)
    return Run(path.name, dict(series), hops)


def _derive(s: Series) -> None:
    """Ground speed and altitude from SIM, and energy integrated from BAT's voltage and current."""
    if "SIM.VN" in s:
        t, vn = s["SIM.VN"]
        s["SIM.Spd"] = (t, [math.hypot(a, b) for a, b in zip(vn, s["SIM.VE"][1])])
        s["SIM.Alt"] = (t, [-d for d in s["SIM.PD"][1]])
    if "BAT.Volt" in s:
        t, volt = s["BAT.Volt"]
        curr = s["BAT.Curr"][1]
        wh, total = [0.0], 0.0
        for i in range(1, len(t)):
            total += 0.5 * (volt[i] * curr[i] + volt[i - 1] * curr[i - 1]) * (t[i] - t[i - 1]) / 3600.0
            wh.append(total)
        s["BAT.Wh"] = (t, wh)


def leg_kinds(times: Sequence[float], ground: Sequence[float], hyb: tuple[list[float], list[float]] | None) -> list[int]:
    """Each SIM sample's kind of leg (index into LEGS): flown off the ground, rolled on the ground
    in a rolling HYB state, standing otherwise. Without HYB, every ground sample counts as rolled."""
    kinds = []
    h_times, h_states = hyb if hyb else ([], [])
    j, state = 0, None
    for t, gnd in zip(times, ground):
        while j < len(h_times) and h_times[j] <= t:
            state = int(h_states[j])
            j += 1
        if not gnd:
            kinds.append(0)
        elif not h_times or state in ROLLING_STATES:
            kinds.append(1)
        else:
            kinds.append(2)
    return kinds


def split_legs(xs: Sequence[float], ys: Sequence[float], kinds: Sequence[int]) -> list[tuple[list, list]]:
    """One (x, y) list pair per kind of leg, None where another kind is drawn; the segment
    into a sample has the sample's kind, so the legs join without a gap."""
    out: list[tuple[list, list]] = [([], []) for _ in LEGS]
    n = len(kinds)
    for i in range(n):
        for k, (lx, ly) in enumerate(out):
            if kinds[i] == k or (i + 1 < n and kinds[i + 1] == k):
                lx.append(xs[i])
                ly.append(ys[i])
            elif lx and lx[-1] is not None:
                lx.append(None)
                ly.append(None)
    return out


@dataclass(frozen=True)
class World:
    """The world file's surfaces (polygon, surface) and boxes (min NE, max NE, height)."""

    surfaces: list[tuple[list[tuple[float, float]], str]]
    obstacles: list[tuple[tuple[float, float], tuple[float, float], float]]


def _pair(value: Any, where: str) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)):
        raise ValueError(f"{where}: expected [north, east] in metres, got {json.dumps(value)[:40]}")
    return float(value[0]), float(value[1])


def _is_number(value: Any) -> TypeGuard[float]:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def load_world(path: Path) -> World:
    """Read and check a world file (SPEC section 16); ReportError naming the file and the problem.

    Keys other than ``surfaces`` and ``obstacles`` are left to the plant and not drawn.
    """
    try:
        doc = json.loads(path.read_text())
    except OSError as exc:
        raise ReportError(f"{path}: cannot read the world file ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ReportError(f"{path}: not a text file") from None
    except json.JSONDecodeError as exc:
        raise ReportError(f"{path}:{exc.lineno}: not JSON: {exc.msg} (column {exc.colno})") from None
    try:
        if not isinstance(doc, dict):
            raise ValueError("expected an object with 'surfaces' and 'obstacles'")
        surfaces = []
        for i, item in enumerate(_list(doc, "surfaces")):
            where = f"surfaces[{i}]"
            if not isinstance(item, dict):
                raise ValueError(f"{where}: expected an object with 'polygon' and 'surface'")
            polygon = item.get("polygon")
            if not isinstance(polygon, list) or len(polygon) < 3:
                raise ValueError(f"{where}.polygon: expected at least 3 [north, east] points")
            points = [_pair(p, f"{where}.polygon[{j}]") for j, p in enumerate(polygon)]
            surface = item.get("surface")
            if isinstance(surface, str):
                if surface not in SURFACE_NAMES:
                    raise ValueError(f"{where}.surface: {surface!r} is none of {', '.join(SURFACE_NAMES)}")
            elif not (_is_number(surface) and CRR_RANGE[0] <= surface <= CRR_RANGE[1]):
                raise ValueError(f"{where}.surface: expected {', '.join(SURFACE_NAMES)} or a C_rr "
                                 f"within {CRR_RANGE[0]:g}..{CRR_RANGE[1]:g}")
            surfaces.append((points, str(surface)))
        obstacles = []
        for i, item in enumerate(_list(doc, "obstacles")):
            where = f"obstacles[{i}]"
            if not isinstance(item, dict):
                raise ValueError(f"{where}: expected an object with 'min', 'max' and 'height'")
            lo, hi = _pair(item.get("min"), f"{where}.min"), _pair(item.get("max"), f"{where}.max")
            if not (lo[0] < hi[0] and lo[1] < hi[1]):
                raise ValueError(f"{where}: 'min' must be south-west of 'max'")
            height = item.get("height")
            if not (_is_number(height) and height > 0):
                raise ValueError(f"{where}.height: expected a number of metres > 0")
            obstacles.append((lo, hi, float(height)))
    except ValueError as exc:
        raise ReportError(f"{path}: {exc}") from None
    return World(surfaces, obstacles)


def _list(doc: dict, key: str) -> list:
    value = doc.get(key, [])
    if not isinstance(value, list):
        raise ValueError(f"'{key}': expected a list")
    return value


# ----------------------------------------------------------------- figures
def _layout(fig: go.Figure, title: str, height: int = 300) -> None:
    fig.update_layout(title=title, height=height, margin={"l": 60, "r": 30, "t": 40, "b": 40},
                      legend={"orientation": "h", "y": -0.2}, template="plotly_white")


def path_figure(world: World | None = None) -> go.Figure:
    """The path from above, east to the right and north up, equal scales: the world's surfaces
    and boxes (when given), then one trace per kind of leg, hops, start and end."""
    import plotly.graph_objects as go
    fig = go.Figure()
    for points, surface in (world.surfaces if world else []):
        fig.add_trace(go.Scatter(x=[e for _, e in points] + [points[0][1]], y=[n for n, _ in points] + [points[0][0]],
                                 fill="toself", mode="lines", line={"width": 0.5, "color": "#999"},
                                 fillcolor=SURFACE_COLOURS.get(surface, "rgba(120,120,200,0.25)"),
                                 name=f"surface: {surface}", legendgroup="surfaces", hoverinfo="name"))
    for lo, hi, height in (world.obstacles if world else []):
        fig.add_trace(go.Scatter(x=[lo[1], hi[1], hi[1], lo[1], lo[1]], y=[lo[0], lo[0], hi[0], hi[0], lo[0]],
                                 fill="toself", mode="lines", line={"color": "#333"}, fillcolor="rgba(40,40,40,0.6)",
                                 name=f"box {height:g} m", legendgroup="boxes", hoverinfo="name"))
    for name, colour in LEGS:
        fig.add_trace(go.Scatter(x=[], y=[], mode="lines", name=name, line={"color": colour, "width": 2.5}))
    fig.update_xaxes(title="east (m)")
    fig.update_yaxes(title="north (m)", scaleanchor="x", scaleratio=1)
    _layout(fig, "Path from above (flown, rolled, standing)", height=520)
    return fig


def panel_figure(panel: Panel, keys: Iterable[str] | None = None) -> go.Figure:
    """A time-series panel with one empty trace per line (only those in ``keys``, when given)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    wanted = set(keys) if keys is not None else None
    lines = [line for line in panel.lines if wanted is None or line.key in wanted]
    fig = make_subplots(specs=[[{"secondary_y": bool(panel.right_unit)}]])
    for line in lines:
        fig.add_trace(go.Scatter(x=[], y=[], mode="lines", name=line.name, line={"dash": line.dash, "width": 1.5}),
                      secondary_y=line.right if panel.right_unit else None)
    fig.update_yaxes(title_text=panel.unit, secondary_y=False)
    if panel.right_unit:
        fig.update_yaxes(title_text=panel.right_unit, secondary_y=True, showgrid=False)
    fig.update_xaxes(title_text="time since boot (s)")
    _layout(fig, panel.title)
    return fig


def timeline_figure() -> go.Figure:
    """The mode (MODE) and the transition's state (HYB) over time, as steps."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots
    fig = make_subplots(rows=2, cols=1, shared_xaxes=True, vertical_spacing=0.08)
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines", line_shape="hv", name="mode (MODE)"), row=1, col=1)
    fig.add_trace(go.Scatter(x=[], y=[], mode="lines", line_shape="hv", name="transition (HYB)"), row=2, col=1)
    fig.update_yaxes(type="category", title_text="mode", row=1, col=1)
    fig.update_yaxes(type="category", title_text="transition", row=2, col=1)
    fig.update_xaxes(title_text="time since boot (s)", row=2, col=1)
    _layout(fig, "Mode and transition timeline", height=380)
    return fig


def mode_name(number: float) -> str:
    return MODE_NAMES.get(int(number), f"mode {int(number)}")


def state_name(number: float) -> str:
    try:
        return HybridState(int(number)).name
    except ValueError:
        return f"state {int(number)}"


def _with_gaps(times: list[float], values: list[float]) -> tuple[list, list]:
    """The series with a None wherever consecutive samples are more than GAP_S apart."""
    xs: list = []
    ys: list = []
    for i, (t, v) in enumerate(zip(times, values)):
        if i and t - times[i - 1] > GAP_S:
            xs.append(None)
            ys.append(None)
        xs.append(t)
        ys.append(v)
    return xs, ys


def report_figures(run: Run, world: World | None = None) -> list[tuple[str, go.Figure]]:
    """Every figure of the report, filled from the log, as (page id, figure)."""
    import plotly.graph_objects as go
    s = run.series
    figures = []
    path = path_figure(world)
    if "SIM.PN" in s:
        t, pn = s["SIM.PN"]
        pe = s["SIM.PE"][1]
        kinds = leg_kinds(t, s["SIM.Gnd"][1], s.get("HYB.State"))
        first_leg = len(path.data) - len(LEGS)
        for k, (xs, ys) in enumerate(split_legs(pe, pn, kinds)):
            path.data[first_leg + k].update(x=xs, y=ys)
        if pn:
            path.add_trace(go.Scatter(x=[pe[0], pe[-1]], y=[pn[0], pn[-1]], mode="markers+text",
                                      text=["start", "end"], textposition="top center",
                                      marker={"size": 10, "color": ["#2ca02c", "#000"]}, name="start / end"))
        if run.hops:
            at = [_nearest(t, h) for h, _ in run.hops]
            path.add_trace(go.Scatter(x=[pe[i] for i in at], y=[pn[i] for i in at], mode="markers",
                                      marker={"symbol": "triangle-up", "size": 12, "color": "#ff7f0e"},
                                      text=[text for _, text in run.hops], name="hop"))
    figures.append(("path", path))
    for panel in PANELS:
        fig = panel_figure(panel)
        for trace, line in zip(fig.data, panel.lines):
            if line.key in s:
                xs, ys = _with_gaps(*s[line.key])
                trace.update(x=xs, y=ys)
        figures.append((panel.id, fig))
    timeline = timeline_figure()
    end_s = max((ts[-1] for ts, _ in s.values() if ts), default=0.0)
    for trace, key, name in ((timeline.data[0], "MODE.ModeNum", mode_name), (timeline.data[1], "HYB.State", state_name)):
        if key in s:
            t, numbers = s[key]
            trace.update(x=t + [end_s], y=[name(n) for n in numbers] + [name(numbers[-1])])
    figures.append(("timeline", timeline))
    return figures


def _nearest(times: list[float], t_s: float) -> int:
    """Index of the sample nearest to ``t_s``."""
    return min(range(len(times)), key=lambda i: abs(times[i] - t_s))


def summary(run: Run) -> dict[str, str]:
    """Headline figures: duration, distance flown and rolled, energy, top altitude."""
    s = run.series
    out = {}
    end_s = max((ts[-1] for ts, _ in s.values() if ts), default=0.0)
    out["duration"] = f"{end_s:.1f} s"
    if "SIM.PN" in s:
        t, pn = s["SIM.PN"]
        pe = s["SIM.PE"][1]
        kinds = leg_kinds(t, s["SIM.Gnd"][1], s.get("HYB.State"))
        dist = [0.0] * len(LEGS)
        for i in range(1, len(t)):
            dist[kinds[i]] += math.hypot(pn[i] - pn[i - 1], pe[i] - pe[i - 1])
        out["flown"] = f"{dist[0]:.1f} m"
        out["rolled"] = f"{dist[1]:.1f} m"
        out["top altitude"] = f"{max(s['SIM.Alt'][1], default=0.0):.1f} m"
    if "BAT.Wh" in s:
        out["energy"] = f"{s['BAT.Wh'][1][-1]:.2f} Wh"
    return out


def page(title: str, figures: Sequence[tuple[str, go.Figure]], head: str = "", extra_script: str = "") -> str:
    """One HTML page: plotly.js inlined once, then every figure in its own div."""
    import plotly.io as pio
    parts = [f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:1em 2em} .fig{max-width:1100px} "
             "#status{font-family:monospace;white-space:pre}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>", head]
    for n, (fig_id, fig) in enumerate(figures):
        parts.append(f"<div class=\"fig\" id=\"fig-{fig_id}\">")
        parts.append(pio.to_html(fig, full_html=False, include_plotlyjs=(n == 0), div_id=fig_id,
                                 config={"displaylogo": False, "responsive": True}))
        parts.append("</div>")
    if extra_script:
        parts.append(f"<script>{extra_script}</script>")
    parts.append("</body></html>\n")
    return "\n".join(parts)


def write_report(log_path: Path, out: Path, world_path: Path | None = None) -> None:
    """Read the log (and the world), write the page; ReportError for a bad input file."""
    world = load_world(world_path) if world_path is not None else None
    run = read_log(log_path)
    rows = "".join(f"<tr><th align=left>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>"
                   for k, v in summary(run).items())
    head = f"<table>{rows}</table>"
    out.write_text(page(f"HyTAQ run {run.name}", report_figures(run, world), head))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, help="DataFlash .BIN log")
    parser.add_argument("--world", type=Path, default=None, help="world file (JSON, SPEC section 16) to draw under the path")
    parser.add_argument("--out", type=Path, required=True, help="output HTML file")
    args = parser.parse_args(argv)
    if not args.log.is_file():
        print(f"hytaq-report: error: {args.log}: no such log file", file=sys.stderr)
        return 2
    try:
        import plotly  # noqa: F401  (the web extra)
    except ImportError:
        print("hytaq-report: error: needs plotly: pip install 'hytaq-sitl[web]'", file=sys.stderr)
        return 2
    try:
        write_report(args.log, args.out, args.world)
    except ReportError as exc:
        print(f"hytaq-report: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
