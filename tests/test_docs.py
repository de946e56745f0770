"""The README stays true: its downstream example is the test that runs."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def test_readme_downstream_example_is_the_file_the_suite_runs():
    readme = (ROOT / "README.md").read_text()
    marker = "A complete test (`tests/test_downstream_example.py`):"
    assert marker in readme
    block = re.search(r"```python\n(.*?)```", readme[readme.index(marker):], re.S)
    assert block is not None
    assert block.group(1) == (ROOT / "tests" / "test_downstream_example.py").read_text()


def test_readme_names_only_files_that_exist():
    readme = (ROOT / "README.md").read_text()
    for path in sorted(set(re.findall(r"`((?:tools|examples|params|tests|docs)/[\w./-]+)`", readme))):
        assert (ROOT / path).exists(), path
