"""Tip pose helpers (no rclpy): Eq. 8 orientation as a unit quaternion, tip position, and the flat
record the kinematics node returns for a query.

Quaternion convention: (x, y, z, w), w >= 0, of R = Rx(pitch) Ry(yaw) (Eq. 8), i.e. the product
q = qx(pitch) * qy(yaw) of the two elementary rotations.
"""
from __future__ import annotations

import math

import numpy as np

from shoulder_ros.model.kinematics import joint_jacobian, motor_jacobian, rotation_matrix, tip_position

__all__ = ["quaternion_from_matrix", "link_quaternion", "QUERY_FIELDS", "query_record", "parse_query_record"]


def quaternion_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(0.0, 1.0 + m[i, i] - m[j, j] - m[k, k]))
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def link_quaternion(pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Quaternion (x, y, z, w) of the link orientation of Eq. 8."""
    return quaternion_from_matrix(rotation_matrix(pitch_rad, yaw_rad))


#: Field labels of a query record (the Float64MultiArray reply of the kinematics node).
QUERY_FIELDS: tuple[str, ...] = (
    "stamp_sec", "stamp_nanosec", "pitch_rad", "yaw_rad", "tip_x_m", "tip_y_m", "tip_z_m", "qx", "qy", "qz", "qw",
    *(f"J_motor_{i}{j}" for i in range(3) for j in range(2)),
    *(f"J_joint_{i}{j}" for i in range(3) for j in range(2)),
)


def query_record(stamp_sec: int, stamp_nanosec: int, pitch_rad: float, yaw_rad: float, link_length_m: float) -> list[float]:
    """Flat record in :data:`QUERY_FIELDS` order: tip pose, Eq. 10 motor Jacobian and Eq. 9 joint Jacobian."""
    pos = tip_position(pitch_rad, yaw_rad, link_length_m)
    quat = link_quaternion(pitch_rad, yaw_rad)
    jm = motor_jacobian(pitch_rad, yaw_rad, link_length_m)
    jq = joint_jacobian(pitch_rad, yaw_rad, link_length_m)
    return [float(stamp_sec), float(stamp_nanosec), pitch_rad, yaw_rad, *map(float, pos), *map(float, quat),
            *map(float, jm.ravel()), *map(float, jq.ravel())]


def parse_query_record(data) -> dict[str, object]:
    """Inverse of :func:`query_record`: dict with stamp, angles, position (3,), quaternion (4,), J_motor, J_joint (3x2)."""
    d = np.asarray(data, dtype=float)
    if d.size != len(QUERY_FIELDS):
        raise ValueError(f"query record has {d.size} values, expected {len(QUERY_FIELDS)}")
    return {"stamp_sec": int(d[0]), "stamp_nanosec": int(d[1]), "pitch_rad": d[2], "yaw_rad": d[3],
            "position_m": d[4:7], "quaternion_xyzw": d[7:11], "J_motor": d[11:17].reshape(3, 2),
            "J_joint": d[17:23].reshape(3, 2)}
