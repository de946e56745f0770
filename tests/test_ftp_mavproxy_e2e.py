"""MAVProxy's ftp and param modules against the real `hytaq-sitl` over TCP (SPEC §17).

The vehicle advertises FTP; the param module loads the parameters by MAVFTP (``@PARAM/param.pck``), and
``ftp list`` / ``ftp get`` fetch a finished log byte for byte.
"""

from __future__ import annotations

import os
import re
import zlib

import pexpect
import pytest
from mavproxy_helper import FLAGS, MAVPROXY, mavproxy_home
from sitl_process import Link, M, Sitl

pytestmark = [pytest.mark.e2e, pytest.mark.peer, pytest.mark.slow,
              pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy not installed")]
MODULES = "--default-modules=link,param,mode,arm,cmdlong,misc,ftp"


def mavproxy_with_ftp(master: str, tmp_path) -> pexpect.spawn:
    env = dict(os.environ, HOME=str(mavproxy_home(tmp_path)), PYTHONUNBUFFERED="1")
    flags = [f for f in FLAGS if not f.startswith("--default-modules")] + [MODULES]
    return pexpect.spawn(str(MAVPROXY), [f"--master={master}", *flags], env=env, cwd=str(tmp_path),
                         encoding="utf-8", timeout=60, echo=False)


def test_mavproxy_loads_parameters_by_ftp_and_gets_a_log(tmp_path):
    state = tmp_path / "vehicle"
    first = Sitl(state, speedup=5.0, log=True)
    link = Link(first.tcp_url)
    link.advance(2.0)
    link.close()
    assert first.stop() == 0
    logs = sorted((state / "logs").glob("*.BIN"))
    assert logs, "the first run wrote no log"
    log = logs[0]
    expected = log.read_bytes()

    sitl = Sitl(state, speedup=5.0)
    try:
        link = Link(sitl.tcp_url, source_system=254)
        count = link.param_request("SYSID_THISMAV").param_count
        assert link.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                            keep=True).result == M.MAV_RESULT_ACCEPTED
        caps = link.wait("AUTOPILOT_VERSION").capabilities
        assert caps == (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                        | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                        | M.MAV_PROTOCOL_CAPABILITY_FTP)
        mp = mavproxy_with_ftp(sitl.tcp_url, tmp_path)
        try:
            mp.expect(r"Received (\d+) parameters \(ftp\)")
            assert int(mp.match.group(1)) == count
            mp.sendline("ftp list logs")
            mp.expect(rf"{re.escape(log.name)}\t(\d+)")
            assert int(mp.match.group(1)) == len(expected)
            out = tmp_path / "got.bin"
            mp.sendline(f"ftp get logs/{log.name} {out}")
            mp.expect(r"Wrote (\d+) bytes")
            assert int(mp.match.group(1)) == len(expected)
            # MAVProxy says "Wrote" before it closes the file: read it once the next command is answered.
            mp.sendline("ftp crc logs/" + log.name)
            mp.expect(r"crc: \S+ 0x([0-9a-f]{8})")
            assert int(mp.match.group(1), 16) == zlib.crc32(expected, 0xFFFFFFFF) ^ 0xFFFFFFFF
            assert out.read_bytes() == expected
        finally:
            mp.close(force=True)
        link.close()
    finally:
        assert sitl.stop() == 0
