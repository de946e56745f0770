"""A MAVSDK-Python ground station that uses the Ftp plugin and reports what it got.

Run as ``python mavsdk_ftp_client.py PORT REMOTE_LOG WORK_DIR``: it listens on
UDP 127.0.0.1:PORT, lists ``/logs``, downloads REMOTE_LOG with and without
burst reads into WORK_DIR, compares CRCs, then creates a directory, uploads,
renames, downloads back and removes a file and the directory, printing one JSON object per
step (``{"step": name, ...}``; a failure prints ``"error"`` and exits 1).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.ftp import FtpAsync
from mavsdk_client import report, run_client

DISCOVERY_TIMEOUT_S = 30.0


async def finish(updates: Any) -> None:
    """Run a download or upload to its end."""
    async for _result, _progress in updates:
        pass


async def run(port: int, remote_log: str, work: Path) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=DISCOVERY_TIMEOUT_S)
        if system is None:
            raise AssertionError("no autopilot")
        ftp = FtpAsync(system)
        listing = await ftp.list_directory("/logs")
        report("list", entries=[[str(e.entry_type), e.name, e.size_bytes] for e in listing.entries])
        for burst in (True, False):
            local = work / ("burst" if burst else "read")
            local.mkdir()
            await finish(ftp.download(remote_log, str(local), burst))
            got = (local / Path(remote_log).name).read_bytes()
            report(f"download_{'burst' if burst else 'read'}", size=len(got), path=str(local / Path(remote_log).name))
        report("identical", same=await ftp.are_files_identical(
            str(work / "burst" / Path(remote_log).name), remote_log))
        upload = work / "upload.txt"
        upload.write_bytes(b"uploaded by MAVSDK\n" * 50)
        await ftp.create_directory("/work")
        await finish(ftp.upload(str(upload), "/work"))
        await ftp.rename("/work/upload.txt", "/work/renamed.txt")
        back = work / "back"
        back.mkdir()
        await finish(ftp.download("/work/renamed.txt", str(back), True))
        report("uploaded", round_trip=(back / "renamed.txt").read_bytes() == upload.read_bytes())
        await ftp.remove_file("/work/renamed.txt")
        await ftp.remove_directory("/work")
        report("removed")


def main() -> int:
    return run_client(run(int(sys.argv[1]), sys.argv[2], Path(sys.argv[3])))


if __name__ == "__main__":
    sys.exit(main())
