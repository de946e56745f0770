"""Files that survive a crash mid-write: the parameter store and the signing key.

A write goes to a temporary file beside the target (``.NAME.*.tmp``), is
synced, renamed over the target and the directory synced, so the target is
always either the old text or the new one. A crash leaves at most the
temporary file, which its owner removes at the next boot.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def fsync_dir(directory: Path) -> None:
    """Make a rename or removal in `directory` durable; raises OSError."""
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomically(path: Path, text: str, mode: int, encoding: str = "utf-8") -> None:
    """Replace `path` by `text` (file mode `mode`); raises OSError, leaving the old file
    and no temporary one."""
    directory = path.parent
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding=encoding) as tmp:
            os.fchmod(tmp.fileno(), mode)
            tmp.write(text)
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    fsync_dir(directory)
