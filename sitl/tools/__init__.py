"""The tools a user runs, installed as console scripts (SPEC section 13).

``hytaq-replay`` (rc_replay), ``hytaq-xbee-monitor`` (xbee_monitor),
``hytaq-range`` (range_analysis) and ``hytaq-logplot`` (logplot); in a
checkout, ``tools/*.py`` run the same code.
"""
