"""The packages, with the repository's data directories installed inside ``sitl``.

``params/`` (vehicle defaults, plant model, mode map, parameter reference)
and ``examples/`` (RC command files) stay where people look for them and are
the only copy: each is mapped to a package (``sitl.params``,
``sitl.examples``), so the wheel, the sdist and an editable install all find
the same files with ``importlib.resources`` (see ``sitl/resources.py``). A new
data directory (e.g. ``worlds/``) gets an ``__init__.py``, a line in
``DATA_PACKAGES``, its file patterns in pyproject's package-data and a name in
``sitl/resources.py``. Everything else is in pyproject.toml.
"""

from setuptools import find_packages, setup

DATA_PACKAGES = {"sitl.params": "params", "sitl.examples": "examples"}

setup(packages=find_packages(include=["hytaq_fw", "hytaq_fw.*", "sitl", "sitl.*"]) + list(DATA_PACKAGES),
      package_dir=DATA_PACKAGES)
