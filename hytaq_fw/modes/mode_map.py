"""Print ``params/custom_mode_map.json`` from the mode table.

    python -m hytaq_fw.modes.mode_map > params/custom_mode_map.json
"""

from __future__ import annotations

import json

from pymavlink import mavutil

from . import custom_mode_map


def main() -> None:
    """Write the map (pymavlink's format) to stdout."""
    print(json.dumps(custom_mode_map(mavutil.mode_mapping_acm), indent=2))


if __name__ == "__main__":
    main()
