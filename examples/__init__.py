"""Installed as ``sitl.examples``: the example RC command files (see setup.py)."""
