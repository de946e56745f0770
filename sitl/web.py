"""``hytaq-sitl --web HOST:PORT``: the report's view of a run, live from the running vehicle.

The simulation calls :meth:`LiveFeed.publish` once a loop; only while a page
is open, and at most every PUBLISH_PERIOD_US of simulated time, it copies a
small snapshot (plain floats read from the plant and the firmware, nothing
written) into a bounded ring under a lock. A stdlib HTTP server in its own
thread serves the page (``/``: the panels of sitl/tools/report.py, plotly.js
inlined) and the snapshots as server-sent events (``/events``) at most every
SEND_PERIOD_S of wall time. With nobody watching the loop pays one attribute
test; the log and the trajectory are the same with or without ``--web``.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from typing import TYPE_CHECKING, Any

from hytaq_fw.motors import OutputKind
from sitl.tools import report

if TYPE_CHECKING:
    from sitl.simulation import Simulation

#: Snapshots: at most one per this much simulated time (us), as the SIM log message.
PUBLISH_PERIOD_US = 40_000
#: Snapshots kept for the pages (a page that falls further behind skips ahead).
RING_SIZE = 2048
#: Wall time between two events to a page (s): 10 updates a second at most.
SEND_PERIOD_S = 0.1
#: Points each live trace keeps in the browser (two minutes of snapshots).
MAX_POINTS = 3000
#: The page redraws its plots this often (ms): five times a second.
REDRAW_PERIOD_MS = 200

#: The snapshot's fields, in order.
FIELDS = ("t", "sim_s", "PN", "PE", "PD", "Gnd", "mode", "state",
          "GRND.TSpd", "GRND.Spd", "GRND.TPit", "GRND.Pit", "GRND.F1", "GRND.F2",
          "WENC.Spd", "SIM.Spd", "ATT.DesPitch", "ATT.Pitch", "SIM.Pitch",
          "CTUN.DAlt", "CTUN.Alt", "BARO.Alt", "SIM.Alt",
          "BAT.Volt", "BAT.Curr", "BAT.EnrgTot", "BAT.CurrTot")
_INDEX = {name: i for i, name in enumerate(FIELDS)}


def snapshot(sim: Simulation) -> tuple[Any, ...]:
    """What the page shows of this instant, as FIELDS; the same quantities the log holds."""
    c = sim.firmware
    s = sim.plant.state
    rolling = c.motor_cmd.kind is OutputKind.PAIRS
    o = c.rolling_ctrl.out
    m = c.mixer
    b = c.battery
    alt = c.altitude
    grnd = (o.target_speed_mps, o.speed_mps, math.degrees(o.target_theta_rad), math.degrees(o.theta_rad),
            m.rear_pair_n, m.front_pair_n) if rolling else (None,) * 6
    return (sim.hal.clock.micros() * 1e-6, sim.time_s, s.pn_m, s.pe_m, s.pd_m, 1 if s.on_ground else 0,
            c.mode_number, int(c.transition.state), *grnd,
            c.odometry.speed_mps, math.hypot(s.vn_mps, s.ve_mps),
            math.degrees(c.attitude.target_pitch_rad), math.degrees(c.ahrs.pitch_rad), math.degrees(s.pitch_rad),
            c.altitude_ctrl.target_alt_m, alt.alt_m, alt.baro_alt_m, -s.pd_m,
            b.voltage_v, b.current_a, b.consumed_wh, b.consumed_mah)


class LiveFeed:
    """The slot between the simulation (writer) and the page server's threads (readers)."""

    def __init__(self) -> None:
        self.watchers = 0  # pages connected to /events; read by the loop without the lock
        self._lock = threading.Lock()
        self._ring: deque[tuple[int, tuple[Any, ...]]] = deque(maxlen=RING_SIZE)
        self._seq = 0
        self._next_us = 0

    def publish(self, sim: Simulation) -> None:
        """Called once a loop: a snapshot when someone watches and one is due."""
        if not self.watchers:
            return
        now_us = sim.hal.clock.sim_us
        if now_us < self._next_us:
            return
        self._next_us = now_us + PUBLISH_PERIOD_US
        shot = snapshot(sim)
        with self._lock:
            self._seq += 1
            self._ring.append((self._seq, shot))

    def since(self, seq: int) -> list[tuple[int, tuple[Any, ...]]]:
        """The snapshots after number ``seq`` still in the ring, oldest first."""
        with self._lock:
            if not self._ring or self._ring[-1][0] <= seq:
                return []
            return [item for item in self._ring if item[0] > seq]

    def watch(self, delta: int) -> None:
        with self._lock:
            self.watchers += delta


class PathSplitter:
    """A page's path, split into legs as the report splits them (report.split_legs), incrementally."""

    def __init__(self) -> None:
        self._last: tuple[float, float, int] | None = None

    def add(self, samples: list[tuple[Any, ...]]) -> list[tuple[list, list]]:
        out: list[tuple[list, list]] = [([], []) for _ in report.LEGS]
        for shot in samples:
            x, y = shot[_INDEX["PE"]], shot[_INDEX["PN"]]
            kind = _leg_kind(shot[_INDEX["Gnd"]], shot[_INDEX["state"]])
            last = self._last
            if last is not None and last[2] != kind:
                out[last[2]][0].append(None)
                out[last[2]][1].append(None)
                out[kind][0].append(last[0])  # the segment into this sample is drawn in its kind
                out[kind][1].append(last[1])
            out[kind][0].append(x)
            out[kind][1].append(y)
            self._last = (x, y, kind)
        return out


def _leg_kind(ground: int, state: int) -> int:
    if not ground:
        return 0
    return 1 if state in report.ROLLING_STATES else 2


def live_figures() -> list[tuple[str, Any]]:
    """The report's figures, empty, with only the lines the vehicle gives live."""
    figures: list[tuple[str, Any]] = [("path", report.path_figure())]
    figures += [(p.id, report.panel_figure(p, FIELDS)) for p in report.PANELS]
    figures.append(("timeline", report.timeline_figure()))
    return figures


def _finite(value: Any) -> Any:
    """A value JSON can carry: NaN and infinities (a diverged estimate) become null, a gap."""
    return value if not isinstance(value, float) or math.isfinite(value) else None


def _round_cm(value: float | None) -> float | None:
    return None if value is None else round(value, 2)


def event(samples: list[tuple[Any, ...]], path: PathSplitter) -> dict[str, Any]:
    """One server-sent event: the status line and, per figure, the points to append to its traces."""
    samples = [tuple(_finite(v) for v in shot) for shot in samples]
    last = samples[-1]
    ts = [shot[0] for shot in samples]
    traces: dict[str, Any] = {}
    legs = path.add(samples)
    traces["path"] = {"idx": list(range(len(legs))), "x": [xs for xs, _ in legs], "y": [ys for _, ys in legs]}
    for panel in report.PANELS:
        keys = [line.key for line in panel.lines if line.key in _INDEX]
        traces[panel.id] = {"idx": list(range(len(keys))), "x": [ts] * len(keys),
                            "y": [[shot[_INDEX[k]] for shot in samples] for k in keys]}
    traces["timeline"] = {"idx": [0, 1], "x": [ts, ts],
                          "y": [[report.mode_name(shot[_INDEX["mode"]]) for shot in samples],
                                [report.state_name(shot[_INDEX["state"]]) for shot in samples]]}
    pd = last[_INDEX["PD"]]
    status = {"sim_s": round(last[_INDEX["sim_s"]], 2), "north_m": _round_cm(last[_INDEX["PN"]]),
              "east_m": _round_cm(last[_INDEX["PE"]]), "alt_m": _round_cm(None if pd is None else -pd),
              "mode": report.mode_name(last[_INDEX["mode"]]), "state": report.state_name(last[_INDEX["state"]])}
    return {"status": status, "traces": traces}


_SCRIPT = """
const statusLine = document.getElementById('status');
const pending = {};
const fmt = (v) => (v === null ? '-' : v.toFixed(2));
const source = new EventSource('/events');
source.onmessage = (msg) => {
  const ev = JSON.parse(msg.data);
  const s = ev.status;
  statusLine.textContent = `t ${fmt(s.sim_s)} s   north ${fmt(s.north_m)} m   east ${fmt(s.east_m)} m` +
    `   altitude ${fmt(s.alt_m)} m   mode ${s.mode}   transition ${s.state}`;
  statusLine.dataset.simS = s.sim_s;
  for (const [id, upd] of Object.entries(ev.traces)) {
    const p = pending[id] || (pending[id] = {idx: upd.idx, x: upd.idx.map(() => []), y: upd.idx.map(() => [])});
    upd.idx.forEach((_, i) => { p.x[i].push(...upd.x[i]); p.y[i].push(...upd.y[i]); });
  }
};
// Redraw what arrived every REDRAW_MS ms: the plots follow at that rate whatever the event rate.
setInterval(() => {
  for (const [id, p] of Object.entries(pending)) {
    if (p.idx.length) Plotly.extendTraces(id, {x: p.x, y: p.y}, p.idx, MAX_POINTS);
    delete pending[id];
  }
}, REDRAW_MS);
""".replace("REDRAW_MS", str(REDRAW_PERIOD_MS)).replace("MAX_POINTS", str(MAX_POINTS))


class WebServer:
    """The page and its events on HOST:PORT, in a daemon thread; ``close`` stops it."""

    def __init__(self, host: str, port: int, feed: LiveFeed) -> None:
        self.feed = feed
        self._closing = threading.Event()
        self._page: bytes | None = None
        self._page_lock = threading.Lock()
        self.httpd = ThreadingHTTPServer((host, port), self._handler())
        self.httpd.daemon_threads = True
        self._thread = threading.Thread(target=self.httpd.serve_forever, name="hytaq-web", daemon=True)
        self._thread.start()

    @property
    def address(self) -> str:
        host, port = self.httpd.server_address[:2]
        return f"{host!s}:{port}"

    def page(self) -> bytes:
        """The live page, built once on first request (plotly.js is several MB)."""
        with self._page_lock:
            if self._page is None:
                head = "<p id=\"status\">waiting for the vehicle...</p>"
                self._page = report.page("HyTAQ live", live_figures(), head, _SCRIPT).encode()
            return self._page

    def _handler(self) -> type[BaseHTTPRequestHandler]:
        server = self

        class Handler(BaseHTTPRequestHandler):
            def log_message(self, format: str, *args: Any) -> None:  # quiet: stderr is the operator's
                pass

            def do_GET(self) -> None:
                if self.path == "/":
                    body = server.page()
                    self.send_response(200)
                    self.send_header("Content-Type", "text/html; charset=utf-8")
                    self.send_header("Content-Length", str(len(body)))
                    self.end_headers()
                    self.wfile.write(body)
                elif self.path == "/events":
                    server._events(self)
                elif self.path == "/favicon.ico":
                    self.send_response(204)
                    self.end_headers()
                else:
                    self.send_error(404)

        return Handler

    def _events(self, handler: BaseHTTPRequestHandler) -> None:
        handler.send_response(200)
        handler.send_header("Content-Type", "text/event-stream")
        handler.send_header("Cache-Control", "no-cache")
        handler.end_headers()
        feed = self.feed
        feed.watch(+1)
        path = PathSplitter()
        seq = 0
        try:
            while not self._closing.is_set():
                items = feed.since(seq)
                if items:
                    seq = items[-1][0]
                    data = json.dumps(event([shot for _, shot in items], path), separators=(",", ":"),
                                      allow_nan=False)
                    handler.wfile.write(f"data: {data}\n\n".encode())
                    handler.wfile.flush()
                self._closing.wait(SEND_PERIOD_S)
        except OSError:  # the page went away
            pass
        finally:
            feed.watch(-1)

    def close(self) -> None:
        self._closing.set()
        self.httpd.shutdown()
        self.httpd.server_close()
        self._thread.join(timeout=2.0)
