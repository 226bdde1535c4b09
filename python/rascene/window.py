"""The multi-frame window `rascened` publishes on `<prefix>/window` at every keyframe.

A window holds the last `frames` keyframes (oldest first, the newest is the
reference r): their voxel grids (or radio frames) as one f32 slice, and in the
`WindowHeader` one `WindowSlot` per keyframe with its pose G_i and the relative
transform T_r<-i = G_r^-1 G_i. The layout must stay byte-identical to the
`#[repr(C)]` Rust structs (`proto/src/window.rs`).
"""

import ctypes
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415357  # ASCII "RASW" as a big-endian u32
VERSION = 1
MAX_WINDOW_FRAMES = 16
CONTENT_VOXEL_GRID = 1
CONTENT_RADIO_FRAME = 2


def window_service_name(prefix: str = "rascene") -> str:
    """Name of both the publish-subscribe and the event service for `prefix`."""
    return f"{prefix}/window"


class WindowSlot(ctypes.Structure):
    """One keyframe of a window (280 bytes, alignment 8)."""

    _fields_ = [
        ("sequence", ctypes.c_uint64),
        ("hw_timestamp_ns", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        # G_i, sensor to world.
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # T_r<-i: keyframe i's sensor frame into the reference's.
        ("relative_position_m", ctypes.c_double * 3),
        ("relative_orientation_xyzw", ctypes.c_double * 4),
        # The same transform, 4 x 4 homogeneous, row-major.
        ("relative_matrix", ctypes.c_double * 16),
        ("relative_valid", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "rascene::WindowSlot"

    def relative_matrix_4x4(self) -> npt.NDArray[np.float64]:
        """T_r<-i as a (4, 4) array."""
        return np.array(self.relative_matrix, dtype=np.float64).reshape(4, 4)


class WindowHeader(ctypes.Structure):
    """The iceoryx2 user header of every window sample (4640 bytes, alignment 8)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        # The reference (newest) keyframe's radio frame fields.
        ("sequence", ctypes.c_uint64),
        ("hw_timestamp_ns", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # Shape of each frame of the payload.
        ("dims", ctypes.c_uint32 * 3),
        ("number_of_elements", ctypes.c_uint32),
        ("elements_per_frame", ctypes.c_uint32),
        ("content", ctypes.c_uint32),
        ("frames", ctypes.c_uint32),
        ("capacity", ctypes.c_uint32),
        ("period_ns", ctypes.c_uint64),
        ("axis_start", ctypes.c_float * 3),
        ("axis_step", ctypes.c_float * 3),
        ("slots", WindowSlot * MAX_WINDOW_FRAMES),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::WindowHeader"

    def used_slots(self) -> list[WindowSlot]:
        """The slots of the keyframes in this window, oldest first."""
        return list(self.slots[: min(self.frames, MAX_WINDOW_FRAMES)])

    def relative_matrices(self) -> npt.NDArray[np.float64]:
        """T_r<-i of every keyframe, shape (frames, 4, 4): the network's relative poses."""
        return np.stack([s.relative_matrix_4x4() for s in self.used_slots()])


def window_frames(header: WindowHeader, values: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The payload as an array of shape (frames, *dims), oldest keyframe first."""
    if header.magic != MAGIC or header.version != VERSION:
        raise ValueError(f"not a window header: magic {header.magic:#x}, version {header.version}")
    if values.size != header.frames * header.elements_per_frame:
        raise ValueError(
            f"{values.size} values, but the header says {header.frames} frames of "
            f"{header.elements_per_frame}"
        )
    return values.reshape((header.frames, *header.dims))


class Window(NamedTuple):
    """One multi-frame window, the seed network's input: the keyframes' values, shape
    (frames, *dims), oldest first (the last is the reference r), and their relative poses
    T_r<-i, shape (frames, 4, 4)."""

    header: WindowHeader
    data: npt.NDArray[np.float32]
    relative_matrices: npt.NDArray[np.float64]

    @property
    def axis_names(self) -> tuple[str, str, str, str]:
        """The axes of `data`, in order: the keyframe, then x, y, z in m (voxel grids) or
        range in m, elevation and azimuth in deg (radio frames)."""
        if self.header.content == CONTENT_RADIO_FRAME:
            return ("keyframe", "range_m", "elevation_deg", "azimuth_deg")
        return ("keyframe", "x_m", "y_m", "z_m")

    def axes(self) -> dict[str, npt.NDArray[np.float64]]:
        """The cell centres along each axis of `data` (the keyframe axis: 0 the oldest)."""
        names = self.axis_names
        out = {names[0]: np.arange(self.data.shape[0], dtype=np.float64)}
        for axis, name in enumerate(names[1:]):
            count = self.data.shape[axis + 1]
            start, step = self.header.axis_start[axis], self.header.axis_step[axis]
            out[name] = start + step * np.arange(count, dtype=np.float64)
        return out


def window(header: WindowHeader, values: npt.NDArray[np.float32]) -> Window:
    """A checked `Window` of a header and its payload values."""
    return Window(header, window_frames(header, values), header.relative_matrices())
