"""MAVLink ground-station interface (ArduPilot's GCS_MAVLink for the HyTAQ)."""

from hytaq_fw.gcs.channel import ChannelStats
from hytaq_fw.gcs.gcs import GCS, gcs_param_defs
from hytaq_fw.gcs.vehicle_interface import GcsTelemetry, GcsVehicle

__all__ = ["GCS", "ChannelStats", "GcsTelemetry", "GcsVehicle", "gcs_param_defs"]
