"""The channels of a modbench recording and their schemas (see docs/recording-format.md)."""

from __future__ import annotations

import json

from recordings.cdr import MessageDef

FORMAT_VERSION = "modbench-session/1"
PROFILE = "modbench"

IMU_BLOCK = MessageDef.parse(
    "modbench/msg/ImuBlock",
    """\
# A block of samples drained from one IMU's FIFO, sensor axes.
int64[] t_ns            # sample times, ns, session host clock (monotonic)
int64 drain_t_ns        # host time of the FIFO drain
float64 accel_lsb       # m/s^2 per accelerometer count
float64 gyro_lsb        # rad/s per gyro count
int16[] raw_accel       # counts, n x 3 row-major (x, y, z)
int16[] raw_gyro        # counts, n x 3 row-major
float32[] temperature   # degC per sample
bool overflow           # the FIFO overflowed before this drain
""",
)

TURNTABLE_BLOCK = MessageDef.parse(
    "modbench/msg/TurntableBlock",
    """\
# A block of turntable state reads; each stamped at the middle of its transaction.
int64[] t_ns            # ns, session host clock
int32[] latency_ns      # duration of each read transaction
int32[] position        # encoder counts, multi-turn (4096 per turn)
float64[] angle         # unwrapped plate angle, rad
float32[] velocity      # rad/s, the servo's own estimate
float32[] current       # A
float32[] voltage       # V
float32[] temperature   # degC
uint8[] hardware_error  # Hardware Error Status bits
""",
)

TRUTH_BLOCK = MessageDef.parse(
    "modbench/msg/TruthBlock",
    """\
# Simulation only: the truth behind one IMU, at a decimation of its sample times.
int64[] t_ns
float64[] specific_force  # n x 3, sensor axes, m/s^2
float64[] rate            # n x 3, sensor axes, rad/s
float64[] accel_bias      # n x 3, m/s^2
float64[] gyro_bias       # n x 3, rad/s
float32[] temperature     # degC
float64[] plate_angle     # rad (zero for the stator)
""",
)

ESTIMATE_BLOCK = MessageDef.parse(
    "modbench/msg/EstimateBlock",
    """\
# The live estimator's state at some times (see docs/estimator-model.md).
int64[] t_ns
string state_names        # comma-separated names of the state vector's entries
float64[] x               # n x k state estimates
float64[] sigma           # n x k 1-sigma (square roots of the covariance diagonal)
""",
)

BASE_MOTION_BLOCK = MessageDef.parse(
    "modbench/msg/BaseMotionBlock",
    """\
# A moving base's motion, corrected for the sensors' estimated biases, per estimator
# window (its mean), in the base frame B (docs/estimator-model.md, A moving base).
int64[] t0_ns             # window start, session clock
int64[] t1_ns             # window end
float64[] value           # n x 3: specific force (m/s^2) or angular rate (rad/s), in B
float64[] sigma           # n x 3: 1-sigma
""",
)

EVENT_SCHEMA = {
    "title": "modbench.Event",
    "description": "A session event: start, profile segment, warning, fault, stop.",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer", "description": "ns, session host clock"},
        "kind": {"type": "string", "enum": ["start", "segment", "warning", "fault", "stop"]},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
    "required": ["t_ns", "kind", "message"],
}

COMMAND_SCHEMA = {
    "title": "modbench.TurntableCommand",
    "description": "A command sent to the turntable (or, with axis tilt, the tilt servo).",
    "type": "object",
    "properties": {
        "t_ns": {"type": "integer"},
        "kind": {
            "type": "string",
            "enum": ["velocity", "position", "torque_on", "torque_off", "mode", "stop"],
        },
        "rate_rad_s": {"type": "number"},
        "angle_rad": {"type": "number"},
        "accel_rad_s2": {"type": "number"},
        "mode": {"type": "string"},
        "axis": {
            "type": "string",
            "enum": ["spin", "tilt"],
            "description": "which servo (absent: spin, the turntable)",
        },
    },
    "required": ["t_ns", "kind"],
}

TIMING_BLOCK = MessageDef.parse(
    "modbench/msg/TimingBlock",
    """\
# How late the scheduler ran one device's drains (IMU FIFOs) or reads (the servos).
string device           # an IMU's name, or "turntable" (the servo reads of a tick)
int64[] t_ns            # when each drain or read was due, ns, session host clock
int32[] late_ns         # how late it started against that (ns; >= 0)
uint16[] fill           # samples in the FIFO at that drain (0 for servo reads)
uint16 capacity         # the FIFO's capacity in samples (0 for servo reads)
""",
)

TOPIC_EVENTS = "/session/events"
TOPIC_COMMANDS = "/turntable/command"
TOPIC_TURNTABLE = "/turntable/state"
#: a two-axis bench: the tilt servo's reads (TurntableBlock too; angle = its own angle)
TOPIC_TILT = "/turntable/tilt/state"
TOPIC_ESTIMATE = "/estimate"
#: a moving base's bias-corrected motion (BaseMotionBlock), live
TOPIC_BASE_FORCE = "/base/specific_force"
TOPIC_BASE_RATE = "/base/rate"


def topic_imu(name: str) -> str:
    return f"/imu/{name}"


def topic_truth(name: str) -> str:
    return f"/truth/{name}"


def topic_timing(device: str) -> str:
    return f"/timing/{device}"


def json_schema_bytes(schema: dict) -> bytes:
    return json.dumps(schema, separators=(",", ":")).encode()


#: `bench apply`: one IMU's samples corrected by a calibration (docs/calibration.md)
IMU_CORRECTED_BLOCK = MessageDef.parse(
    "modbench/msg/ImuCorrectedBlock",
    """\
# A block of one IMU's samples corrected by a calibration: v = (I + E)^-1 (z - bias).
int64[] t_ns            # sample times, ns, the recording's clock
float64[] accel         # n x 3 row-major, m/s^2, the frame named in the file's metadata
float64[] gyro          # n x 3 row-major, rad/s
float32[] temperature   # degC per sample
""",
)


def topic_corrected(name: str) -> str:
    return f"/corrected/{name}"
