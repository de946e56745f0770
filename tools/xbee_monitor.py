#!/usr/bin/env python3
"""`hytaq-xbee-monitor` from a checkout: the code is sitl/tools/xbee_monitor.py."""

import sys

from sitl.tools.xbee_monitor import main

if __name__ == "__main__":
    sys.exit(main())
