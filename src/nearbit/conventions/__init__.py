"""Frames, rotations, quaternions and the classic survey formulas (docs/conventions.md)."""
from .rotations import (  # noqa: F401
    angles_from_dcm, angles_from_quat, dcm_from_angles, dcm_from_quat, earth_field_ned,
    quat_conjugate, quat_from_angles, quat_from_dcm, quat_from_rotvec, quat_multiply,
    quat_normalize, rot_x, rot_y, rot_z, rotvec_from_quat, skew, tool_axis,
)
from .formulas import (  # noqa: F401
    angle_diff_deg, circular_mean, circular_std, dip_angle, gravity_toolface, inclination,
    magnetic_azimuth, magnetic_toolface, survey_angles, toolface_offset, total_field,
    total_gravity, wrap_2pi, wrap_deg, wrap_pi,
)
