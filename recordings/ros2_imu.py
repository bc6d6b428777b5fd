"""``sensor_msgs/msg/Imu`` in CDR, many samples at once (``bench export --ros2``).

The message has a fixed layout once its ``frame_id`` is fixed: the header (stamp,
frame_id), then 37 float64 (orientation, 9 covariance, angular velocity, 9, linear
acceleration, 9), aligned to 8 bytes from the end of the 4-byte encapsulation
header. So n samples encode as one (n, size) byte matrix, a row per message.
REP-145 conventions: the sensor's frame, specific force (gravity included, +g up
at rest), rad/s and m/s^2; no orientation (``orientation_covariance[0] = -1``).
"""

from __future__ import annotations

import numpy as np

from recordings.cdr import CDR_LE_HEADER

SCHEMA_NAME = "sensor_msgs/msg/Imu"
#: the ros2msg definition with its dependencies, as ROS 2 bag tooling stores it
SCHEMA_TEXT = """\
std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""


def encode_imu(
    stamp_ns: np.ndarray,
    frame_id: str,
    gyro: np.ndarray,
    accel: np.ndarray,
    gyro_cov: np.ndarray,
    accel_cov: np.ndarray,
) -> np.ndarray:
    """(n, size) uint8: row i is message i's CDR bytes (header included)."""
    stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
    n = stamp_ns.shape[0]
    fid = frame_id.encode("utf-8") + b"\x00"
    head = 4 + 4 + 4 + len(fid)  # sec, nanosec, length, frame_id (after the CDR header)
    pad = -head % 8
    size = 4 + head + pad + 37 * 8
    out = np.zeros((n, size), dtype=np.uint8)
    out[:, :4] = np.frombuffer(CDR_LE_HEADER, dtype=np.uint8)
    sec = np.floor_divide(stamp_ns, 1_000_000_000)
    nsec = stamp_ns - sec * 1_000_000_000
    out[:, 4:8] = sec.astype("<i4").view(np.uint8).reshape(n, 4)
    out[:, 8:12] = nsec.astype("<u4").view(np.uint8).reshape(n, 4)
    out[:, 12:16] = np.frombuffer(np.array([len(fid)], dtype="<u4").tobytes(), dtype=np.uint8)
    out[:, 16 : 16 + len(fid)] = np.frombuffer(fid, dtype=np.uint8)
    body = np.zeros((n, 37), dtype="<f8")
    body[:, 3] = 1.0  # orientation: identity quaternion (x, y, z, w), marked unknown below
    body[:, 4] = -1.0  # orientation_covariance[0] = -1: no orientation estimate
    body[:, 13:16] = gyro
    body[:, 16:25] = np.asarray(gyro_cov, dtype=float).reshape(-1, 9)
    body[:, 25:28] = accel
    body[:, 28:37] = np.asarray(accel_cov, dtype=float).reshape(-1, 9)
    start = 4 + head + pad
    out[:, start:] = body.view(np.uint8).reshape(n, 37 * 8)
    return out


def decode_imu(data: bytes) -> dict[str, object]:
    """One message back (tests, and a reader without the ROS 2 decoder)."""
    import struct

    if data[:4] != CDR_LE_HEADER:
        raise ValueError("not little-endian CDR")
    sec, nsec, ln = struct.unpack_from("<iII", data, 4)
    frame_id = data[16 : 16 + ln - 1].decode("utf-8")
    head = 12 + ln
    start = 4 + head + (-head % 8)
    body = np.frombuffer(data, dtype="<f8", count=37, offset=start)
    return {
        "stamp_ns": sec * 1_000_000_000 + nsec,
        "frame_id": frame_id,
        "orientation": body[0:4],
        "orientation_covariance": body[4:13],
        "angular_velocity": body[13:16],
        "angular_velocity_covariance": body[16:25],
        "linear_acceleration": body[25:28],
        "linear_acceleration_covariance": body[28:37],
    }
