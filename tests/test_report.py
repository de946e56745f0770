"""Pictures of a run: tools/report.py's page from a log, and hytaq-sitl --web's live page.

The pages are checked by content in headless Chromium (Debian's, driven by
Playwright): no console errors, the number of plotly figures and the points
of their traces. Screenshots go next to each test's files (tmp_path).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import pytest

from sitl.tools import report
from sitl.vehicle_handle import SitlProcess

pytest_plugins = ["pytester"]
ROOT = Path(__file__).resolve().parents[1]
CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
#: Arm (rudder), select ROLLING on the ground, throttle up: a run that rolls from 4 s on.
ROLL_RC = "time_s,ch1,ch2,ch3,ch4,ch5\n0.0,1500,1500,1000,1500,1000\n1.0,,,,2000,\n3.0,,,,1500,1550\n4.0,,,1700,,\n"
WORLD = {"surfaces": [{"polygon": [[0, 0], [0, 20], [10, 20], [10, 0]], "surface": "carpet"}],
         "obstacles": [{"min": [30, -5], "max": [31, 5], "height": 1.2}]}
SITL_ARGS = ["--no-out", "--xbee", "none", "--tcp", "127.0.0.1:0"]


def run_offline(state: Path, rc_file: Path, duration_s: float) -> Path:
    """A run at --speedup 0; its DataFlash log."""
    cmd = [sys.executable, "-m", "sitl", "--rc-file", str(rc_file), "--speedup", "0", "--duration", str(duration_s),
           *SITL_ARGS, "--state-dir", str(state)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return state / "logs" / "00000001.BIN"


@pytest.fixture(scope="module")
def demo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return run_offline(tmp_path_factory.mktemp("demo"), ROOT / "examples" / "demo_mission.csv", 65)


@pytest.fixture
def roll_rc(tmp_path: Path) -> Path:
    path = tmp_path / "roll.csv"
    path.write_text(ROLL_RC)
    return path


@pytest.fixture
def browser() -> Iterator:
    """Headless Chromium (the system's), through Playwright."""
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} is absent: `make test` installs Debian's chromium (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api", reason="Playwright is in the test extra")
    with sync_api.sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
        try:
            yield chromium
        finally:
            chromium.close()


def open_page(browser, url: str) -> tuple:
    """A page at ``url`` and the list its console errors and uncaught exceptions go to."""
    page = browser.new_page(viewport={"width": 1200, "height": 900})
    errors: list[str] = []
    page.on("console", lambda msg: errors.append(msg.text) if msg.type == "error" else None)
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(url)
    return page, errors


#: Per plotly figure on the page: its id and the number of non-null points of each trace.
FIGURES_JS = """[...document.querySelectorAll('.js-plotly-plot')].map(d =>
    [d.id, d.data.map(t => (t.y || []).filter(v => v !== null && v !== undefined).length)])"""


def figures(page) -> dict[str, list[int]]:
    return dict(page.evaluate(FIGURES_JS))


# ------------------------------------------------------------------- world files
@pytest.mark.parametrize("text, problem", [
    ("{\n  \"surfaces\": [\n", ":3: not JSON"),
    ("[]", "expected an object"),
    ('{"surfaces": {}}', "'surfaces': expected a list"),
    ('{"surfaces": [{"polygon": [[0, 0], [1, 1]], "surface": "carpet"}]}', "surfaces[0].polygon: expected at least 3"),
    ('{"surfaces": [{"polygon": [[0, 0], [1, 1], [0, "x"]], "surface": "carpet"}]}', "surfaces[0].polygon[2]"),
    ('{"surfaces": [{"polygon": [[0, 0], [1, 1], [0, 1]], "surface": "ice"}]}', "'ice' is none of"),
    ('{"surfaces": [{"polygon": [[0, 0], [1, 1], [0, 1]], "surface": 2}]}', "C_rr within 0..0.5"),
    ('{"obstacles": [{"min": [1, 1], "max": [0, 2], "height": 1}]}', "obstacles[0]: 'min' must be south-west"),
    ('{"obstacles": [{"min": [0, 0], "max": [1, 1], "height": -1}]}', "obstacles[0].height"),
    ('{"obstacles": [{"min": [0, 0], "max": [1, 1]}]}', "obstacles[0].height"),
])
def test_bad_world_file_exits_2_naming_file_and_problem(tmp_path, capsys, text, problem):
    world = tmp_path / "world.json"
    world.write_text(text)
    log = tmp_path / "run.BIN"
    log.write_bytes(b"")
    out = tmp_path / "run.html"
    assert report.main([str(log), "--world", str(world), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"hytaq-report: error: {world}") and problem in err
    assert len(err.splitlines()) == 1
    assert not out.exists()


def test_good_world_file_is_read(tmp_path):
    world = tmp_path / "world.json"
    world.write_text(json.dumps({**WORLD, "ramps": []}))  # other keys are the plant's
    w = report.load_world(world)
    assert w.surfaces == [([(0, 0), (0, 20), (10, 20), (10, 0)], "carpet")]
    assert w.obstacles == [((30, -5), (31, 5), 1.2)]


def test_missing_or_foreign_log_exits_2(tmp_path, capsys):
    out = tmp_path / "run.html"
    assert report.main([str(tmp_path / "none.BIN"), "--out", str(out)]) == 2
    assert "none.BIN: no such log file" in capsys.readouterr().err
    junk = tmp_path / "junk.BIN"
    junk.write_bytes(b"not a log at all" * 10)
    assert report.main([str(junk), "--out", str(out)]) == 2
    assert f"{junk}:" in capsys.readouterr().err
    assert not out.exists()


# ------------------------------------------------------------------------ legs
def test_legs_told_apart_by_ground_contact_and_transition_state():
    rolling, on_ground = int(report.HybridState.ROLLING), int(report.HybridState.ON_GROUND)
    times = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    ground = [1, 0, 0, 1, 1, 1]
    hyb = ([0.0, 2.5, 4.5], [on_ground, rolling, on_ground])
    assert report.leg_kinds(times, ground, hyb) == [2, 0, 0, 1, 1, 2]
    assert report.leg_kinds(times, ground, None) == [1, 0, 0, 1, 1, 1]  # no HYB: the ground is rolled
    flown, rolled, standing = report.split_legs([0, 1, 2, 3, 4, 5], [0] * 6, [2, 0, 0, 1, 1, 2])
    assert flown[0] == [0, 1, 2, None]  # the segment into sample 1 is flown, so sample 0 starts it
    assert rolled[0] == [2, 3, 4, None]
    assert standing[0] == [0, None, 4, 5]


# --------------------------------------------------------------- the report
@pytest.mark.e2e
def test_report_of_demo_mission(demo_log, tmp_path):
    run = report.read_log(demo_log)
    figs = dict(report.report_figures(run))
    assert len(figs) == 8
    legs = {t.name: [v for v in t.y if v is not None] for t in figs["path"].data if t.name in ("flown", "rolled")}
    assert len(legs["flown"]) > 50 and len(legs["rolled"]) > 50  # climbed, then rolled
    timeline = figs["timeline"].data
    assert list(dict.fromkeys(timeline[0].y)) == ["STABILIZE", "ALT_HOLD", "ROLLING", "BRAKE"]
    assert "ROLLING" in timeline[1].y and "FLYING" in timeline[1].y
    energy = run.series["BAT.Wh"][1][-1]
    assert energy == pytest.approx(run.series["BAT.EnrgTot"][1][-1], rel=0.05)  # the firmware integrates too
    out = tmp_path / "run.html"
    world = tmp_path / "world.json"
    world.write_text(json.dumps(WORLD))
    assert report.main([str(demo_log), "--world", str(world), "--out", str(out)]) == 0
    text = out.read_text()
    assert "<script src=" not in text and "<link" not in text  # self-contained
    assert "surface: carpet" in text and "box 1.2 m" in text


@pytest.mark.e2e
def test_report_renders_in_chromium(demo_log, tmp_path, browser):
    out = tmp_path / "run.html"
    world = tmp_path / "world.json"
    world.write_text(json.dumps(WORLD))
    assert report.main([str(demo_log), "--world", str(world), "--out", str(out)]) == 0
    page, errors = open_page(browser, out.as_uri())
    page.wait_for_function("document.querySelectorAll('.js-plotly-plot .main-svg').length >= 8")
    figs = figures(page)
    assert set(figs) == {"path", "speed", "pitch", "altitude", "thrust", "battery", "energy", "timeline"}
    assert sum(1 for counts in figs.values() if counts and max(counts) > 0) >= 7  # path + six plots, drawn
    path = page.evaluate("document.getElementById('path').data.map(t => t.name)")
    assert {"flown", "rolled", "surface: carpet", "box 1.2 m"} <= set(path)
    assert page.locator("#path .scatterlayer .trace").count() >= 5  # in the SVG, not only the data
    page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
    assert errors == []


# ------------------------------------------------------------------ live view
def read_events(url: str, count: int, timeout_s: float = 30.0) -> list[tuple[float, dict]]:
    """The first ``count`` server-sent events of ``url``, with the wall time each arrived."""
    events = []
    with urllib.request.urlopen(url, timeout=timeout_s) as stream:
        for raw in stream:
            line = raw.decode()
            if line.startswith("data: "):
                events.append((time.monotonic(), json.loads(line[6:])))
                if len(events) == count:
                    break
    return events


@pytest.mark.e2e
def test_live_events_follow_the_vehicle_and_change_nothing_in_the_log(tmp_path, roll_rc):
    sitl = SitlProcess([*SITL_ARGS, "--speedup", "1", "--web", "127.0.0.1:0", "--rc-file", str(roll_rc),
                        "--duration", "9"], tmp_path / "live")
    try:
        host_port = sitl.ready["web"][0]
        assert host_port.startswith("127.0.0.1:") and not host_port.endswith(":0")
        events = read_events(f"http://{host_port}/events", 40)
        assert sitl.wait(60) == 0
    finally:
        if sitl.alive():
            sitl.stop()
    arrived = [t for t, _ in events]
    rate_hz = (len(arrived) - 2) / (arrived[-1] - arrived[1])  # the first event carries what was waiting
    assert rate_hz >= 5.0
    status = [e["status"] for _, e in events]
    assert all(b["sim_s"] > a["sim_s"] for a, b in zip(status, status[1:]))
    assert {"path", "speed", "pitch", "altitude", "thrust", "battery", "energy", "timeline"} == set(events[0][1]["traces"])
    live_log = sitl.log_path
    assert live_log is not None
    quiet_log = run_offline(tmp_path / "quiet", roll_rc, 9)
    assert live_log.read_bytes() == quiet_log.read_bytes()


@pytest.mark.e2e
def test_web_argument_checked(tmp_path):
    done = subprocess.run([sys.executable, "-m", "sitl", *SITL_ARGS, "--web", "127.0.0.1:http",
                           "--state-dir", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "--web '127.0.0.1:http'" in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.mark.e2e
def test_live_page_advances_in_chromium(tmp_path, roll_rc, browser):
    sitl = SitlProcess([*SITL_ARGS, "--speedup", "1", "--web", "127.0.0.1:0", "--rc-file", str(roll_rc)],
                       tmp_path / "live")
    try:
        page, errors = open_page(browser, f"http://{sitl.ready['web'][0]}/")
        page.wait_for_function("document.querySelectorAll('.js-plotly-plot').length >= 8")
        read_js = "[Number(document.getElementById('status').dataset.simS || -1), document.getElementById('status').textContent]"
        page.wait_for_function("Number(document.getElementById('status').dataset.simS || -1) > 6")  # rolling by now
        first_s, first_text = page.evaluate(read_js)
        page.wait_for_function(f"Number(document.getElementById('status').dataset.simS) > {first_s + 1.5}")
        second_s, second_text = page.evaluate(read_js)
        assert second_s > first_s and second_text != first_text
        east = [float(text.split("east ")[1].split()[0]) for text in (first_text, second_text)]
        north = [float(text.split("north ")[1].split()[0]) for text in (first_text, second_text)]
        assert abs(east[1] - east[0]) + abs(north[1] - north[0]) > 0.5  # it moved, and the page shows it
        assert "ROLLING" in second_text
        figs = figures(page)
        assert figs["path"][1] > 10  # the rolled leg is drawn
        assert max(figs["speed"]) > 10 and max(figs["timeline"]) > 10
        page.screenshot(path=str(tmp_path / "live.png"), full_page=True)
        assert errors == []
    finally:
        sitl.stop()


# ------------------------------------------------------------- pytest plugin


@pytest.mark.e2e
def test_plugin_writes_pictures_of_a_failed_test_only(pytester, pytestconfig):
    pytester.makepyfile("""
        import signal
        from pathlib import Path

        def _keep(vehicle, name):
            Path(name).write_text(str(vehicle.state_dir))

        def test_fails(hytaq_vehicle):
            _keep(hytaq_vehicle, "failed.txt")
            hytaq_vehicle.delay_sim_time(1.0)
            assert False, "on purpose"

        def test_passes(hytaq_vehicle):
            _keep(hytaq_vehicle, "passed.txt")
            hytaq_vehicle.delay_sim_time(1.0)

        def test_killed_then_fails(hytaq_vehicle):
            hytaq_vehicle.process.proc.send_signal(signal.SIGKILL)
            hytaq_vehicle.process.proc.wait()
            assert False, "on purpose"
    """)
    inner = [] if pytestconfig.pluginmanager.has_plugin("hytaq_sitl") else ["-p", "sitl.pytest_plugin"]
    result = pytester.runpytest(*inner, "-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=2, errors=1)  # the killed emulator also fails its teardown
    failed = Path((pytester.path / "failed.txt").read_text()) / "logs"
    passed = Path((pytester.path / "passed.txt").read_text()) / "logs"
    assert "Path from above" in (failed / "00000001.html").read_text()
    assert (passed / "00000001.BIN").is_file() and not list(passed.glob("*.html"))


def _shot(**values) -> tuple:
    from sitl import web
    return tuple(values.get(name, 0.0) for name in web.FIELDS)


def test_live_path_is_split_as_the_report_splits_it():
    from sitl import web
    rolling, standing = int(report.HybridState.ROLLING), int(report.HybridState.ON_GROUND)
    legs = [(1, standing), (0, 0), (0, 0), (1, rolling), (1, rolling), (1, standing), (0, 0), (1, rolling)] * 3
    shots = [_shot(PE=float(i), PN=float(-i), Gnd=gnd, state=state) for i, (gnd, state) in enumerate(legs)]
    splitter = web.PathSplitter()
    live: list[tuple[list, list]] = [([], []) for _ in report.LEGS]
    for batch in (shots[:1], shots[1:5], shots[5:6], shots[6:]):  # as the events cut them
        for (xs, ys), (bx, by) in zip(live, splitter.add(batch)):
            xs += bx
            ys += by
    kinds = [web._leg_kind(gnd, state) for gnd, state in legs]
    expected = report.split_legs([float(i) for i in range(len(legs))], [float(-i) for i in range(len(legs))], kinds)
    for (xs, ys), (ex, ey) in zip(live, expected):
        while ex and ex[-1] is None:  # the report closes a leg the live page leaves open
            ex.pop()
            ey.pop()
        while xs and xs[-1] is None:
            xs.pop()
            ys.pop()
        assert (xs, ys) == (ex, ey)


def test_live_event_carries_no_nan():
    from sitl import web
    shots = [_shot(t=0.04 * i, sim_s=0.04 * i, **{"BAT.Volt": float("nan"), "PN": float("inf")}) for i in range(3)]
    ev = web.event(shots, web.PathSplitter())
    text = json.dumps(ev, allow_nan=False)  # would raise on NaN
    assert ev["status"]["north_m"] is None and "NaN" not in text
    battery = ev["traces"]["battery"]
    assert battery["y"][0] == [None, None, None] and len(battery["x"][0]) == 3
