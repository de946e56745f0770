#!/usr/bin/env python3
"""`hytaq-range` from a checkout: the code is sitl/tools/range_analysis.py."""

import sys

from sitl.tools.range_analysis import main

if __name__ == "__main__":
    sys.exit(main())
