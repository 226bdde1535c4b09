"""The radio frame wire format published by `rascened` and helpers to interpret it.

A radio frame is one beamformed magnitude cube s(range, elevation, azimuth) in
linear amplitude (not dB), carried as an iceoryx2 slice of f32 with a
`RadioFrameHeader` as the iceoryx2 user header. The layout below must stay
byte-identical to the `#[repr(C)]` Rust struct of the daemon.
"""

import ctypes
import enum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415343  # ASCII "RASC" as a big-endian u32
VERSION = 1


class FrameFlags(enum.IntFlag):
    """Bits of `RadioFrameHeader.flags`."""

    POSE_VALID = 1 << 0
    CALIBRATED = 1 << 1
    ADC_CLIPPED = 1 << 2
    INCOMPLETE = 1 << 3
    SIMULATED = 1 << 4
    PAYLOAD = 1 << 5
    RF_OFF = 1 << 6
    # sys_timestamp_ns from a system clock no time daemon disciplined; still a measurement.
    CLOCK_UNSYNCHRONISED = 1 << 7
    # the board/system clock mapping was not settled; still a measurement.
    CLOCK_UNSETTLED = 1 << 8


# Plain module-level names for callers that test bits with `header.flags & SIMULATED`.
POSE_VALID = FrameFlags.POSE_VALID
CALIBRATED = FrameFlags.CALIBRATED
ADC_CLIPPED = FrameFlags.ADC_CLIPPED
INCOMPLETE = FrameFlags.INCOMPLETE
SIMULATED = FrameFlags.SIMULATED
PAYLOAD = FrameFlags.PAYLOAD
RF_OFF = FrameFlags.RF_OFF
CLOCK_UNSYNCHRONISED = FrameFlags.CLOCK_UNSYNCHRONISED
CLOCK_UNSETTLED = FrameFlags.CLOCK_UNSETTLED
# A frame with any of these bits is not a measurement of the scene (RF off for the whole burst
# or part of it, or samples missing): skip it wherever the scene matters.
NOT_A_MEASUREMENT = FrameFlags.INCOMPLETE | FrameFlags.RF_OFF

_KNOWN_FLAG_BITS = int(sum(FrameFlags))


def format_flags(flags: int) -> str:
    """Readable form of `flags`, e.g. "calibrated|simulated"; unknown bits in hex."""
    names = [str(flag.name).lower() for flag in FrameFlags if flags & flag]
    unknown_bits = flags & ~_KNOWN_FLAG_BITS
    if unknown_bits:
        names.append(f"{unknown_bits:#x}")
    return "|".join(names) or "none"


class RadioFrameHeader(ctypes.Structure):
    """The iceoryx2 user header of every radio frame sample (144 bytes, alignment 8)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        # Board frame counter; a gap means frames were lost.
        ("sequence", ctypes.c_uint64),
        # Frame start on the board clock.
        ("hw_timestamp_ns", ctypes.c_uint64),
        # Frame start on CLOCK_REALTIME.
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        # Sensor pose in the world frame.
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # [n_range, n_elevation, n_azimuth]; payload index is (r*n_el + e)*n_az + a.
        ("dims", ctypes.c_uint32 * 3),
        ("number_of_elements", ctypes.c_uint32),
        ("range_start_m", ctypes.c_float),
        ("range_step_m", ctypes.c_float),
        ("azimuth_start_deg", ctypes.c_float),
        ("azimuth_step_deg", ctypes.c_float),
        ("elevation_start_deg", ctypes.c_float),
        ("elevation_step_deg", ctypes.c_float),
        ("noise_floor", ctypes.c_float),
        ("peak", ctypes.c_float),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]` of the header."""
        return "rascene::RadioFrameHeader"

    @property
    def shape(self) -> tuple[int, int, int]:
        """`(n_range, n_elevation, n_azimuth)`, the shape of the payload cube."""
        n_range, n_elevation, n_azimuth = self.dims
        return (n_range, n_elevation, n_azimuth)

    @property
    def is_measurement(self) -> bool:
        """RF was on for the frame's whole burst and its samples are whole."""
        return self.flags & NOT_A_MEASUREMENT == 0

    def __repr__(self) -> str:
        return (
            f"RadioFrameHeader(sequence={self.sequence}, "
            f"hw_timestamp_ns={self.hw_timestamp_ns}, flags={format_flags(self.flags)}, "
            f"shape={self.shape})"
        )


class RadioFrameError(ValueError):
    """A received sample does not match the radio frame contract."""


def validate_header(header: RadioFrameHeader) -> None:
    """Raise `RadioFrameError` unless `header` is a frame this module understands."""
    if header.magic != MAGIC:
        raise RadioFrameError(
            f"radio frame header magic is {header.magic:#010x}, expected {MAGIC:#010x}"
        )
    if header.version != VERSION:
        raise RadioFrameError(
            f"radio frame header version is {header.version}, this module reads version {VERSION}"
        )
    n_range, n_elevation, n_azimuth = header.shape
    expected_elements = n_range * n_elevation * n_azimuth
    if header.number_of_elements != expected_elements:
        raise RadioFrameError(
            f"radio frame header number_of_elements is {header.number_of_elements}, but "
            f"dims {list(header.shape)} hold {expected_elements} cells"
        )


class RadioFrame(NamedTuple):
    """One received frame: a copy of its header and a copy of its magnitude cube."""

    header: RadioFrameHeader
    # float32, shape header.shape = (n_range, n_elevation, n_azimuth), owned by Python.
    data: npt.NDArray[np.float32]

    # The axes of `data`, in order (the names of `axes()`).
    AXES = ("range_m", "elevation_deg", "azimuth_deg")

    def axes(self) -> dict[str, npt.NDArray[np.float64]]:
        """The cell centres along each axis of `data`: range in m, elevation (toward +z) and
        azimuth (from boresight toward +x) in degrees."""
        return {
            "range_m": range_axis_m(self.header),
            "elevation_deg": elevation_axis_deg(self.header),
            "azimuth_deg": azimuth_axis_deg(self.header),
        }


def _axis(start: float, step: float, count: int) -> npt.NDArray[np.float64]:
    return start + step * np.arange(count, dtype=np.float64)


def range_axis_m(header: RadioFrameHeader) -> npt.NDArray[np.float64]:
    """Range of each range-bin centre in metres (length n_range)."""
    return _axis(header.range_start_m, header.range_step_m, header.shape[0])


def elevation_axis_deg(header: RadioFrameHeader) -> npt.NDArray[np.float64]:
    """Elevation of each cell centre in degrees, positive toward +z (length n_elevation)."""
    return _axis(header.elevation_start_deg, header.elevation_step_deg, header.shape[1])


def azimuth_axis_deg(header: RadioFrameHeader) -> npt.NDArray[np.float64]:
    """Azimuth of each cell centre in degrees, from boresight toward +x (length n_azimuth)."""
    return _axis(header.azimuth_start_deg, header.azimuth_step_deg, header.shape[2])


class Cell(NamedTuple):
    """Centre coordinates and magnitude of one cell of the cube."""

    range_m: float
    azimuth_deg: float
    elevation_deg: float
    value: float


def strongest_cell(
    header: RadioFrameHeader, data: npt.NDArray[np.float32], min_range_m: float = 0.0
) -> Cell:
    """The cell with the largest magnitude among range bins at or beyond `min_range_m`.

    `min_range_m` lets callers skip the bins close to the antenna, where direct
    coupling between transmitter and receiver dominates.
    """
    if data.shape != header.shape:
        raise ValueError(f"data shape {data.shape} does not match header dims {header.shape}")
    ranges_m = range_axis_m(header)
    in_range = ranges_m >= min_range_m
    if not in_range.any() or data.size == 0:
        raise ValueError(f"frame has no cells at or beyond {min_range_m} m")
    candidates = np.where(in_range[:, np.newaxis, np.newaxis], data, -np.inf)
    r, e, a = np.unravel_index(int(np.argmax(candidates)), candidates.shape)
    return Cell(
        range_m=float(ranges_m[r]),
        azimuth_deg=float(azimuth_axis_deg(header)[a]),
        elevation_deg=float(elevation_axis_deg(header)[e]),
        value=float(data[r, e, a]),
    )
