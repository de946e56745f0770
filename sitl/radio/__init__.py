"""The emulated XBee radio pair and the station's serial interface (XBEE.md)."""

from sitl.radio.transport import (
    NullPort,
    PtyPort,
    StationPort,
    TcpServerPort,
    open_station_port,
)
from sitl.radio.xbee import StationModule, VehicleUart, XbeeLink

__all__ = [
    "NullPort",
    "PtyPort",
    "StationModule",
    "StationPort",
    "TcpServerPort",
    "VehicleUart",
    "XbeeLink",
    "open_station_port",
]
