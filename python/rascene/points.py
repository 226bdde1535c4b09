"""The point cloud `rascened` publishes on `<prefix>/points` once per sensing frame when
`[outputs.points]` is enabled (proto/MESSAGES.md).

The radio frame's CFAR detections as a `[Point]` payload with a `PointsHeader`. Both must stay
byte-identical to the `#[repr(C)]` Rust structs (`proto/src/points.rs`).
"""

import ctypes
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415350  # ASCII "RASP" as a big-endian u32
VERSION = 2  # 2: `Point` gained `flags` (32 bytes)

# `Point.flags` bits: the detection lies at the radio frame grid's edge, and the target may lie
# beyond it; that axis's coordinate is the edge cell's centre, the grid's limit.
POINT_FLAG_AZIMUTH_EDGE = 1 << 0  # outermost azimuth cell
POINT_FLAG_ELEVATION_EDGE = 1 << 1  # outermost elevation cell
POINT_FLAG_RANGE_EDGE = 1 << 2  # first or last range cell


def points_service_name(prefix: str = "rascene") -> str:
    """Name of both the publish-subscribe and the event service for `prefix`."""
    return f"{prefix}/points"


class Point(ctypes.Structure):
    """One detection (32 bytes, alignment 4)."""

    _fields_ = [
        # Sensor-frame position (x right, y boresight, z up), m.
        ("x_m", ctypes.c_float),
        ("y_m", ctypes.c_float),
        ("z_m", ctypes.c_float),
        # The radio frame's magnitude at the detected cell (linear amplitude).
        ("intensity", ctypes.c_float),
        # Range, m, and direction, deg, of the detection (interpolated between cells).
        ("range_m", ctypes.c_float),
        ("azimuth_deg", ctypes.c_float),
        ("elevation_deg", ctypes.c_float),
        # POINT_FLAG_* bits.
        ("flags", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::Point"


class PointsHeader(ctypes.Structure):
    """Header of every point cloud sample (112 bytes, alignment 8).

    Bytes 8..96 (sequence to orientation) are the radio frame's, at the same offsets.
    """

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        # The radio frame's sequence (board frame counter).
        ("sequence", ctypes.c_uint64),
        ("hw_timestamp_ns", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        # The radio frame's flags (rascene.FrameFlags).
        ("flags", ctypes.c_uint64),
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # Points in the payload.
        ("number_of_elements", ctypes.c_uint32),
        # Detections before `max_points` kept the strongest.
        ("detections", ctypes.c_uint32),
        # CFAR threshold above the background power (the lower of the range ring's and the
        # range reference's, proto/MESSAGES.md), dB.
        ("threshold_db", ctypes.c_float),
        # Cells nearer than this are not searched (the Tx->Rx leakage zone), m.
        ("min_range_m", ctypes.c_float),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::PointsHeader"


# `Point` as a numpy structured dtype, little-endian.
_POINT_FIELDS = [name for name, *_ in Point._fields_]
POINT_DTYPE: np.dtype[np.void] = np.dtype(
    {
        "names": _POINT_FIELDS,
        "formats": ["<u4" if name == "flags" else "<f4" for name in _POINT_FIELDS],
        "offsets": [getattr(Point, name).offset for name in _POINT_FIELDS],
        "itemsize": ctypes.sizeof(Point),
    }
)


def point_array(
    header: PointsHeader,
    payload: "npt.NDArray[Any] | bytes | bytearray | memoryview | ctypes.Array[Point]",
) -> npt.NDArray[np.void]:
    """The payload as a structured array of `number_of_elements` points with the fields of
    `Point` (`POINT_DTYPE`), e.g. `points["x_m"]`. `payload` holds the payload's bytes: bytes,
    a numpy array of any dtype, or a ctypes array of `Point`. Copies nothing when it can."""
    if header.magic != MAGIC or header.version != VERSION:
        raise ValueError(f"not a points header: magic {header.magic:#x}, version {header.version}")
    if isinstance(payload, np.ndarray):
        raw = np.ascontiguousarray(payload).reshape(-1).view(np.uint8)
    else:
        raw = np.frombuffer(memoryview(payload).cast("B"), dtype=np.uint8)
    if raw.size % POINT_DTYPE.itemsize:
        raise ValueError(
            f"a payload of {raw.size} bytes is not whole {POINT_DTYPE.itemsize}-byte points"
        )
    points = raw.view(POINT_DTYPE)
    if points.size != header.number_of_elements:
        raise ValueError(
            f"payload of {points.size} points; the header says {header.number_of_elements}"
        )
    return points


class Points(NamedTuple):
    """One frame's detections: the header and a structured array of `header.number_of_elements`
    points with the fields of `Point` (`points["x_m"]`, `points["intensity"]`, ...)."""

    header: PointsHeader
    points: npt.NDArray[np.void]

    def xyz_m(self) -> npt.NDArray[np.float32]:
        """The positions, shape (n, 3): x, y, z in m, sensor frame (x right, y boresight, z up)."""
        return np.stack([self.points["x_m"], self.points["y_m"], self.points["z_m"]], axis=1)


def points(header: PointsHeader, payload: Any) -> Points:
    """Checked `Points` of a header and its payload (see `point_array`)."""
    return Points(header, point_array(header, payload))
