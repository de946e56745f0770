"""MAVLink ground-station interface (ArduPilot's GCS_MAVLink for the HyTAQ)."""

from hytaq_fw.gcs.channel import ChannelStats
from hytaq_fw.gcs.gcs import GCS, gcs_param_defs

__all__ = ["GCS", "ChannelStats", "gcs_param_defs"]
