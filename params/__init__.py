"""Installed as ``sitl.params``: the vehicle defaults, the plant model and the mode map (see setup.py)."""
