"""A MAVSDK-Python ground station that lists the vehicle's logs and downloads them.

Run as ``python mavsdk_logs_client.py PORT OUT_DIR``: it listens on UDP
127.0.0.1:PORT, lists the logs with the LogFiles plugin and downloads each
into OUT_DIR as ``ID.bin``, printing one JSON object per step
(``{"step": name, ...}``; a failure prints ``"error"`` and exits 1). MAVSDK's
native calls block in C, so the test runs this in a subprocess under a timeout.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.log_files import LogFilesAsync, LogFilesResult
from mavsdk_client import report, run_client

DISCOVERY_TIMEOUT_S = 30.0


async def run(port: int, out_dir: Path) -> None:
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as mavsdk:
        await mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await mavsdk.first_autopilot(timeout_s=DISCOVERY_TIMEOUT_S)
        if system is None:
            raise AssertionError(f"no autopilot within {DISCOVERY_TIMEOUT_S} s")
        logs = LogFilesAsync(system)
        entries = await logs.get_entries()
        report("entries", entries=[{"id": e.id, "date": e.date, "size_bytes": e.size_bytes}
                                   for e in entries])
        for entry in entries:
            path = out_dir / f"{entry.id}.bin"
            t0 = time.monotonic()
            async for result, _progress in logs.download_log_file(entry, str(path)):
                if result == LogFilesResult.SUCCESS:
                    break
            report("downloaded", id=entry.id, path=str(path), wall_s=time.monotonic() - t0)
        logs.destroy()


def main() -> int:
    return run_client(run(int(sys.argv[1]), Path(sys.argv[2])))


if __name__ == "__main__":
    sys.exit(main())
