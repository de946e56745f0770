#!/usr/bin/env python3
"""`hytaq-replay` from a checkout: the code is sitl/tools/rc_replay.py."""

import sys

from sitl.tools.rc_replay import main

if __name__ == "__main__":
    sys.exit(main())
