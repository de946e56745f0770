"""The parameter store when the machine misbehaves: no descriptors, no space, read-only, crashes.

An acknowledged value must reach the store (the reserve makes room), a save
that cannot happen is reported to the ground station and retried, and no
failure of the disk stops the vehicle, its reboot or its exit.
"""

from __future__ import annotations

import errno
import os
import resource
import subprocess
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from closed_loop import VEHICLE_DEFAULTS
from sitl_process import Link, Sitl

from hytaq_fw.enums import Severity
from hytaq_fw.params import ParamStore, ParamTable, ParamType, param
from sitl import main as sitl_main
from sitl.endpoints import open_endpoint
from sitl.simulation import SimOptions, Simulation

RESERVE = ".eeprom.parm.reserve"


def make_table() -> ParamTable:
    return ParamTable([
        param("SIM_CRR", ParamType.REAL32, 0.015, 0.0, 0.3, "", "Rolling resistance coefficient"),
        param("FLTMODE1", ParamType.INT8, 0, 0, 40, "", "Flight mode 1"),
    ])


def stored(path: Path) -> dict[str, str]:
    lines = [line.split() for line in path.read_text().splitlines() if not line.startswith("#")]
    return {name: value for name, value in lines}


def simulation(state_dir: Path, gcs: bool = False) -> Simulation:
    ports = [open_endpoint("tcp:127.0.0.1:0")] if gcs else []
    return Simulation(SimOptions(state_dir=state_dir, defaults_files=[VEHICLE_DEFAULTS], log=False, speedup=0.0),
                      ports)


def texts(sim: Simulation) -> list[str]:
    return [text for _, _, text in sim.firmware.messages]


def fail_writes(monkeypatch: pytest.MonkeyPatch, code: int = errno.EROFS) -> None:
    """Every new file in any directory fails as on a read-only file system."""
    def refuse(*args: object, **kwargs: object) -> tuple[int, str]:
        raise OSError(code, os.strerror(code))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)


@pytest.fixture
def few_descriptors() -> Iterator[None]:
    """Lower this process's descriptor limit a little above what it uses (restored after)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    in_use = len(os.listdir("/proc/self/fd")) if os.path.isdir("/proc/self/fd") else 64
    resource.setrlimit(resource.RLIMIT_NOFILE, (in_use + 16, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_NOFILE, (soft, hard))


def exhaust_descriptors() -> list[int]:
    """Open /dev/null until the process has no descriptor left; returns them."""
    fds = []
    while True:
        try:
            fds.append(os.open(os.devnull, os.O_RDONLY))
        except OSError as err:
            assert err.errno == errno.EMFILE
            return fds


def test_a_save_with_every_descriptor_taken_uses_the_reserve(tmp_path, few_descriptors):
    table = make_table()
    store = ParamStore(table, tmp_path / "eeprom.parm")
    store.load()
    fds = exhaust_descriptors()
    try:
        table.set("SIM_CRR", 0.09)
        assert store.poll(1.0) is None, store.error
        table.set("FLTMODE1", 2)
        assert store.poll(1.5) is None, store.error
        with pytest.raises(OSError):  # the reserve is held again: still no descriptor to spare
            fds.append(os.open(os.devnull, os.O_RDONLY))
    finally:
        for fd in fds:
            os.close(fd)
    assert stored(tmp_path / "eeprom.parm") == {"FLTMODE1": "2", "SIM_CRR": "0.09"}
    assert sorted(p.name for p in tmp_path.iterdir()) == [RESERVE, "eeprom.parm"]
    store.close()


@pytest.fixture
def small_disk(tmp_path) -> Iterator[Path]:
    """A 512 kB tmpfs (needs the right to mount: skipped elsewhere)."""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=512k", "tmpfs", str(mount_point)],
                            capture_output=True)
    if result.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here")
    try:
        yield mount_point
    finally:
        subprocess.run(["umount", "-l", str(mount_point)], check=False)


def fill(directory: Path) -> None:
    """Write a file until the disk is full."""
    with open(directory / "filler", "wb", buffering=0) as f:
        try:
            while True:
                f.write(bytes(4096))
        except OSError as err:
            assert err.errno == errno.ENOSPC


def test_a_save_on_a_full_disk_uses_the_reserve(small_disk):
    table = make_table()
    store = ParamStore(table, small_disk / "eeprom.parm")
    store.load()
    fill(small_disk)
    for n in range(1, 6):  # the reserve is taken back after each save
        table.set("SIM_CRR", n * 0.01)
        assert store.poll(n * 1.0) is None, store.error
        assert stored(small_disk / "eeprom.parm") == {"SIM_CRR": str(n * 0.01)}
    # Taken back whole but for the page the store now holds that it did not before.
    assert (small_disk / RESERVE).stat().st_size >= ParamStore.RESERVE_BYTES - 4096
    assert sorted(p.name for p in small_disk.iterdir()) == [RESERVE, "eeprom.parm", "filler"]
    store.close()


def test_leftover_temporary_files_are_removed_at_boot(tmp_path):
    (tmp_path / "eeprom.parm").write_text("SIM_CRR 0.09\n")
    for name in (".eeprom.parm.k3j_x9a1.tmp", ".eeprom.parm.zz000000.tmp"):
        (tmp_path / name).write_text("SIM_CRR 0.")  # a save killed halfway
    (tmp_path / "notes.tmp").write_text("not the store's")
    table = make_table()
    ParamStore(table, tmp_path / "eeprom.parm").load()
    assert table.get("SIM_CRR") == 0.09
    assert sorted(p.name for p in tmp_path.iterdir()) == [RESERVE, "eeprom.parm", "notes.tmp"]


def test_a_corrupt_store_that_cannot_be_moved_aside_still_boots_on_defaults(tmp_path, monkeypatch):
    (tmp_path / "eeprom.parm").write_bytes(b"SIM_CRR 0.09\n\xff\xfe\n")

    def read_only(src: object, dst: object) -> None:
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(os, "rename", read_only)
    table = make_table()
    store = ParamStore(table, tmp_path / "eeprom.parm")
    [warning] = store.load()
    assert warning == ("eeprom.parm corrupt (line 2: not a text line); cannot move it aside "
                       "(Read-only file system), using defaults")
    assert table.changed_from_default() == {}
    # A save would overwrite it: it is moved aside first, or the save waits.
    table.set("FLTMODE1", 2)
    assert store.flush() is False and store.error == "Read-only file system"
    assert (tmp_path / "eeprom.parm").read_bytes() == b"SIM_CRR 0.09\n\xff\xfe\n"
    monkeypatch.undo()
    assert store.flush()
    assert (tmp_path / "eeprom.parm.corrupt-1").read_bytes() == b"SIM_CRR 0.09\n\xff\xfe\n"
    assert stored(tmp_path / "eeprom.parm") == {"FLTMODE1": "2"}


@pytest.mark.parametrize("line", [b"x" * 13_000 + b" 1\n", b"SIM_CRR 1 " + b"\xc3\xa9" * 6_000 + b"\n"])
def test_a_store_with_a_huge_line_is_reported_briefly(tmp_path, line):
    # The warning quotes the line: cut short, ASCII only, so its STATUSTEXT fits a few chunks.
    (tmp_path / "eeprom.parm").write_bytes(line)
    sim = simulation(tmp_path, gcs=True)
    sim.run(0.5)
    [warning] = [t for t in texts(sim) if "corrupt" in t]
    assert len(warning.encode()) <= 160 and warning.isascii(), warning
    assert warning.endswith("moved to eeprom.parm.corrupt-1, using defaults")
    sim.close()


def test_a_read_only_store_is_reported_and_reboot_and_exit_survive(tmp_path, monkeypatch):
    sim = simulation(tmp_path)
    sim.run(1.0)
    fail_writes(monkeypatch)
    fw = sim.firmware
    fw.params.set("GRND_SPD_MAX", 4.5, source="GCS")
    sim.run(1.0)
    assert fw.params.values["GRND_SPD_MAX"] == 4.5  # live: PARAM_VALUE says 4.5
    failed = "Param store: could not save: Read-only file system; values live, not stored"
    assert [m for m in fw.messages if m[2] == failed] == [(fw.messages[-1][0], int(Severity.ERROR), failed)]
    assert fw.param_store.error == "Read-only file system"
    fw.request_reboot()
    sim.run(0.5)  # the reboot happens; the new firmware boots from what the disk holds
    assert sim.firmware is not fw and sim.firmware.params.values["GRND_SPD_MAX"] == 6.0
    sim.close()
    monkeypatch.undo()
    assert not (tmp_path / "eeprom.parm").exists()


def test_the_emulator_exits_0_when_the_parameters_cannot_be_saved(tmp_path, monkeypatch, capsys):
    fail_writes(monkeypatch, errno.ENOSPC)
    argv = ["--speedup", "0", "--duration", "1", "--tcp", "127.0.0.1:0", "--no-out", "--xbee", "none",
            "--no-log", "--state-dir", str(tmp_path), "--defaults", str(VEHICLE_DEFAULTS)]
    original_build = sitl_main.build

    def build_and_change(args: list[str]):  # a ground station changes a value before the exit
        sim, ready, duration = original_build(args)
        sim.firmware.params.set("GRND_SPD_MAX", 4.5, source="GCS")
        return sim, ready, duration

    monkeypatch.setattr(sitl_main, "build", build_and_change)
    assert sitl_main.main(argv) == 0
    err = capsys.readouterr().err
    assert "hytaq-sitl: parameters not saved: No space left on device" in err


def test_on_a_disk_the_log_filled_values_are_stored_and_sigterm_exits_0(small_disk):
    # The real emulator, logging onto a 512 kB disk until it is full.
    with Sitl(small_disk, log=True) as sitl:
        link = Link(sitl.tcp_url)
        link.wait_text("Logging stopped", sim_timeout_s=600.0)
        assert os.statvfs(small_disk).f_bavail == 0
        ack = link.param_set("GRND_SPD_MAX", 4.5)
        assert ack.param_value == 4.5
        link.advance(1.0)
        assert stored(small_disk / "eeprom.parm")["GRND_SPD_MAX"] == "4.5"
        ack = link.param_set("GRND_SPD_MAX", 5.5)
        link.close()
        assert sitl.stop() == 0, sitl.stderr_tail()
    assert stored(small_disk / "eeprom.parm")["GRND_SPD_MAX"] == "5.5"


def test_a_reboot_with_every_descriptor_taken_keeps_the_stored_values(tmp_path, few_descriptors):
    sim = simulation(tmp_path)
    sim.firmware.params.set("GRND_SPD_MAX", 4.5, source="GCS")
    sim.run(1.0)
    fds = exhaust_descriptors()
    try:
        sim.firmware.request_reboot()
        sim.run(0.5)
        fw = sim.firmware
        assert fw.params.values["GRND_SPD_MAX"] == 4.5
        assert not [t for t in texts(sim) if "corrupt" in t or "Param store" in t], texts(sim)
        fw.params.set("GRND_SPD_MAX", 5.5, source="GCS")
        sim.run(1.0)
        assert fw.param_store.error is None
    finally:
        for fd in fds:
            os.close(fd)
    assert stored(tmp_path / "eeprom.parm")["GRND_SPD_MAX"] == "5.5"
    assert not list(tmp_path.glob("eeprom.parm.corrupt-*"))
    sim.close()
