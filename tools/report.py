#!/usr/bin/env python3
"""`hytaq-report` from a checkout: the code is sitl/tools/report.py."""

import sys

from sitl.tools.report import main

if __name__ == "__main__":
    sys.exit(main())
