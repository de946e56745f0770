"""`python -m sitl`: the same as the `hytaq-sitl` command."""

from sitl.main import main

raise SystemExit(main())
