"""Deprecated: the state conversions moved to cell.conversions (kept for one step)."""

from cell.conversions import *  # noqa: F401,F403
from cell.conversions import (  # noqa: F401
    accel_msg, array_fields, array_msg, clock_msg, ConversionError, diagnostic_msg,
    joint_state_arrays, joint_state_msg, JointArrays, pose_arrays, pose_msg, stamp_ns,
    time_msg, tool_state_from_msgs, twist_msg, WORLD_FRAME)
