#!/usr/bin/env python3
"""`hytaq-logplot` from a checkout: the code is sitl/tools/logplot.py."""

import sys

from sitl.tools.logplot import main

if __name__ == "__main__":
    sys.exit(main())
