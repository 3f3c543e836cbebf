"""MAVLink 2 message layouts framed at C speed (comms/mavlink_wire.py), for the codec
(comms/mavlink_codec.py) and the receiver (comms/mavlink_receiver.py).

pymavlink supplies each layout (message id, CRC_EXTRA, struct format); the asserts
below pin the wire (struct) order of the fields read back, and the layouts are
asserted equal to pymavlink's in tests/test_mavlink_wire.py.
"""
from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as _mav

from comms.mavlink_wire import Layout


def _layout(cls: Any) -> Layout:
    return Layout(cls.id, cls.crc_extra, cls.unpacker.format)


_ODOMETRY = _layout(_mav.MAVLink_odometry_message)
_SETPOINT = _layout(_mav.MAVLink_set_position_target_local_ned_message)
# wire (struct) order of the fields read back; the layouts are asserted equal to
# pymavlink's in tests/test_mavlink_wire.py
assert _mav.MAVLink_odometry_message.ordered_fieldnames[:6] == [
    "time_usec", "x", "y", "z", "q", "vx"] and _ODOMETRY.size == 233
assert _mav.MAVLink_set_position_target_local_ned_message.ordered_fieldnames == [
    "time_boot_ms", "x", "y", "z", "vx", "vy", "vz", "afx", "afy", "afz", "yaw", "yaw_rate",
    "type_mask", "target_system", "target_component", "coordinate_frame"]
_ODOM_TIME, _ODOM_X, _ODOM_Y, _ODOM_Q, _ODOM_VX, _ODOM_YAWSPEED = 0, 1, 2, slice(4, 8), 8, 13
_ODOM_FRAME, _ODOM_CHILD = 56, 57  # after 14 scalars/quaternion and 2 x 21 covariances
_HEARTBEAT = _layout(_mav.MAVLink_heartbeat_message)
_GLOBAL_POSITION = _layout(_mav.MAVLink_global_position_int_message)
_ATTITUDE = _layout(_mav.MAVLink_attitude_message)
_NAMED_FLOAT = _layout(_mav.MAVLink_named_value_float_message)
assert _mav.MAVLink_heartbeat_message.ordered_fieldnames == [
    "custom_mode", "type", "autopilot", "base_mode", "system_status", "mavlink_version"]
assert _mav.MAVLink_named_value_float_message.ordered_fieldnames == ["time_boot_ms", "value", "name"]
assert _mav.MAVLink_attitude_message.ordered_fieldnames == _mav.MAVLink_attitude_message.fieldnames
assert _mav.MAVLink_global_position_int_message.ordered_fieldnames == \
    _mav.MAVLink_global_position_int_message.fieldnames
_FAST = {"ODOMETRY": _ODOMETRY, "SET_POSITION_TARGET_LOCAL_NED": _SETPOINT, "HEARTBEAT": _HEARTBEAT}
