"""The MAVLink adapter in one import: codec + receiver (comms/mavlink_codec.py and
comms/mavlink_receiver.py) and UDP endpoint + tlog writer (comms/mavlink_udp.py)."""
from comms.mavlink_codec import (
    AUTOPILOT_COMPONENT,
    EARTH_RADIUS_M,
    MAV_TYPE_SUBMARINE,
    MAV_TYPE_SURFACE_BOAT,
    MAV_TYPES,
    PLANT_COMPONENT,
    SETPOINT_FRAME,
    SETPOINT_TYPE_MASK,
    MavlinkCodec,
    local_from_global,
    quantize_measurement,
    quantize_setpoint,
    wrap_pi,
)
from comms.mavlink_receiver import MavlinkReceiver, measurement_from_msg, setpoint_from_msg
from comms.mavlink_udp import PortInUseError, TlogWriter, UdpEndpoint

__all__ = [
    "AUTOPILOT_COMPONENT", "EARTH_RADIUS_M", "MAV_TYPES",
    "MAV_TYPE_SUBMARINE", "MAV_TYPE_SURFACE_BOAT", "PLANT_COMPONENT", "SETPOINT_FRAME",
    "SETPOINT_TYPE_MASK", "MavlinkCodec", "MavlinkReceiver", "PortInUseError", "TlogWriter",
    "UdpEndpoint", "local_from_global", "measurement_from_msg", "quantize_measurement",
    "quantize_setpoint", "setpoint_from_msg", "wrap_pi",
]
