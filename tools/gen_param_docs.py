#!/usr/bin/env python3
"""Generate params/README.md, the parameter reference, from the declarations.

    python tools/gen_param_docs.py           # rewrite params/README.md
    python tools/gen_param_docs.py --check   # exit 1 if it is stale
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hytaq_fw.params import render_param_reference
from hytaq_fw.vehicle import all_param_defs
from sitl.sim_params import SIM_PARAMS

DEFAULT_OUTPUT = Path(__file__).resolve().parents[1] / "params" / "README.md"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output", type=Path, default=DEFAULT_OUTPUT,
                        help="where the reference goes (default: %(default)s)")
    parser.add_argument("--check", action="store_true",
                        help="do not write; exit 1 if the file differs from the declarations")
    args = parser.parse_args(argv)
    text = render_param_reference(all_param_defs(SIM_PARAMS))
    current = args.output.read_text(encoding="utf-8") if args.output.exists() else None
    if args.check:
        if current != text:
            print(f"{args.output} is stale: run tools/gen_param_docs.py", file=sys.stderr)
            return 1
        return 0
    if current != text:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text, encoding="utf-8")
        print(f"wrote {args.output}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
