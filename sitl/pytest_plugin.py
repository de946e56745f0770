"""pytest plugin: the emulator as a hardware-in-the-loop stand-in for CI.

Fixtures:

- ``hytaq_sitl`` -- a factory. ``hytaq_sitl(speedup=5, surface="turf",
  rc_file=..., params={...})`` starts ``hytaq-sitl`` on free ports (MAVLink
  TCP on 127.0.0.1:0, no UDP output, no radio, state in ``tmp_path``), waits
  for READY, connects over TCP and returns a :class:`~sitl.vehicle_handle.Vehicle`.
- ``hytaq_vehicle`` -- one such vehicle with the defaults.

At teardown each emulator gets SIGTERM and must exit with code 0 (its log
flushed, at ``vehicle.log_path``). When a test fails, the emulator's stderr
is added to the report, and the pictures of its run (``hytaq-report``, with the
`web` extra) are written next to its log, ``logs/NNNNNNNN.html``. ``--hytaq-speedup X`` changes the default speedup
(10) of every emulator, e.g. ``--hytaq-speedup 1`` to watch one in a ground
station.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest

from sitl.main import DEFAULT_PARAMS
from sitl.vehicle_handle import SitlProcess, Vehicle

DEFAULT_SPEEDUP = 10.0
_RUNNING = pytest.StashKey[list["SitlVehicle"]]()
_FAILED = pytest.StashKey[bool]()


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("hytaq", "HyTAQ emulator")
    group.addoption("--hytaq-speedup", type=float, default=None, metavar="X",
                    help=f"default --speedup of the emulators the fixtures start ({DEFAULT_SPEEDUP:g})")


class SitlVehicle(Vehicle):
    """A :class:`Vehicle` that owns its emulator process."""

    process: SitlProcess

    @property
    def log_path(self) -> Path | None:
        """The DataFlash log of the run (complete once :meth:`stop` returned)."""
        return self.process.log_path

    @property
    def state_dir(self) -> Path:
        return self.process.state_dir

    @property
    def ready(self) -> dict[str, list[str]]:
        """The READY line's fields (``tcp``, ``out``, ``xbee``)."""
        return self.process.ready

    def stop(self) -> int:
        """Close the link, SIGTERM the emulator; its exit code."""
        self.close()
        return self.process.stop()


def _write_params(path: Path, params: Mapping[str, float]) -> Path:
    path.write_text("".join(f"{name} {value!r}\n" for name, value in params.items()))
    return path


@pytest.fixture
def hytaq_sitl(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """Factory of emulators: ``hytaq_sitl(**options) -> SitlVehicle``.

    Options: ``speedup``, ``surface`` (name or Crr), ``rc_file``, ``params``
    (a mapping applied as a defaults file over ``params/hytaq.parm``, so it
    is in force from boot), ``seed``, ``instance``, ``home``, ``log``
    (DataFlash log, default True), ``tlog`` (True records the session to
    ``state_dir/session.tlog`` stamped with simulated time), ``clock_hz``,
    ``extra_args`` (more command-line arguments) and ``state_dir``.
    """
    default_speedup = request.config.getoption("--hytaq-speedup") or DEFAULT_SPEEDUP
    running: list[SitlVehicle] = []
    request.node.stash[_RUNNING] = running

    def start(*, speedup: float | None = None, surface: str | float | None = None,
              rc_file: str | os.PathLike[str] | None = None, params: Mapping[str, float] | None = None,
              seed: int | None = None, instance: int | None = None, home: str | None = None,
              log: bool = True, tlog: bool = False, clock_hz: float = 0.0,
              extra_args: Iterable[str] = (), state_dir: str | os.PathLike[str] | None = None) -> SitlVehicle:
        state = Path(state_dir) if state_dir is not None else tmp_path_factory.mktemp("hytaq")
        speed = default_speedup if speedup is None else speedup
        args = ["--tcp", "127.0.0.1:0", "--no-out", "--xbee", "none", "--speedup", f"{speed:g}"]
        if params:
            args += ["--defaults", str(DEFAULT_PARAMS),
                     "--defaults", str(_write_params(state / "test_defaults.parm", params))]
        if surface is not None:
            args += ["--surface", str(surface)]
        if rc_file is not None:
            args += ["--rc-file", str(rc_file)]
        if seed is not None:
            args += ["--seed", str(seed)]
        if instance is not None:
            args += ["--instance", str(instance)]
        if home is not None:
            args += ["--home", home]
        if not log:
            args.append("--no-log")
        args += list(extra_args)
        process = SitlProcess(args, state)
        try:
            vehicle = SitlVehicle(process.tcp_url, process=process, speedup=speed or None,
                                  tlog_path=state / "session.tlog" if tlog else None, clock_hz=clock_hz)
        except BaseException:
            process.kill()
            raise
        running.append(vehicle)
        return vehicle

    yield start

    problems = []
    for vehicle in running:
        vehicle.close()
        code = vehicle.process.returncode
        if code is None:
            try:
                code = vehicle.process.stop()
            except Exception as exc:  # report every emulator, then fail
                problems.append(str(exc))
                continue
        if code != 0:
            problems.append(f"hytaq-sitl exited with code {code}\n{vehicle.process.stderr_tail()}")
    if request.node.stash.get(_FAILED, False):
        for vehicle in running:
            _write_pictures(vehicle.log_path)
    if problems:
        pytest.fail("\n\n".join(problems), pytrace=False)


def _write_pictures(log_path: Path | None) -> None:
    """The report of a failed test's run next to its log; never an error of its own."""
    if log_path is None or not log_path.is_file():
        return
    try:
        from sitl.tools.report import write_report
        write_report(log_path, log_path.with_suffix(".html"))
    except Exception:  # plotly missing, a log cut short: the test's own failure is what matters
        pass


@pytest.fixture
def hytaq_vehicle(hytaq_sitl) -> SitlVehicle:
    """An emulator with the default options (speedup 10), connected over TCP."""
    return hytaq_sitl()


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """Add every emulator's stderr to the report of a failed test."""
    report = yield
    if report.failed and call.when == "call":
        item.stash[_FAILED] = True
    if report.failed and call.when != "teardown":  # teardown failures carry the stderr already
        running: list[SitlVehicle] = item.stash.get(_RUNNING, [])
        for n, vehicle in enumerate(running, start=1):
            report.sections.append((f"hytaq-sitl {n} stderr ({vehicle.process.state_dir})",
                                    vehicle.process.stderr_text() or "(empty)"))
    return report
