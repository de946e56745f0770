"""The data files shipped inside the package, found with ``importlib.resources``.

The repository's ``params/`` and ``examples/`` are installed as the packages
``sitl.params`` and ``sitl.examples`` (setup.py maps them), so an installed
wheel and an editable checkout read the same files through the same lookup,
from any working directory.
"""

from __future__ import annotations

import atexit
from contextlib import ExitStack
from importlib.resources import as_file, files
from pathlib import Path

PARAMS = "sitl.params"      # hytaq.parm, hytaq_model.json, custom_mode_map.json, README.md
EXAMPLES = "sitl.examples"  # the example RC command files

# Files extracted from a zipped install stay until the process exits (a
# plain directory install hands out its own paths and extracts nothing).
_extracted = ExitStack()
atexit.register(_extracted.close)


def data_path(package: str, name: str) -> Path:
    """The file ``name`` of the data package ``package`` as a path on disk.

    A path, not a stream, because the files also go to child processes
    (``--defaults``) and into error messages. Raises ``FileNotFoundError``
    naming what is missing.
    """
    resource = files(package) / name
    if not resource.is_file():
        raise FileNotFoundError(f"{name}: no such file in the package data {package}")
    return _extracted.enter_context(as_file(resource))

