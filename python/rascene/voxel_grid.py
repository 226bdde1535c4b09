"""The voxel grid `rascened` publishes on `<prefix>/voxel_grid` once per sensing frame when
`[outputs.voxel_grid]` is enabled (proto/MESSAGES.md).

The radio frame resampled onto a Cartesian grid in the sensor frame (x right, y boresight,
z up), linear amplitude, as a `[f32]` payload with a `VoxelGridHeader`. The header must stay
byte-identical to the `#[repr(C)]` Rust struct (`proto/src/voxel_grid.rs`).
"""

import ctypes
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415356  # ASCII "RASV" as a big-endian u32
VERSION = 1


def voxel_grid_service_name(prefix: str = "rascene") -> str:
    """Name of both the publish-subscribe and the event service for `prefix`."""
    return f"{prefix}/voxel_grid"


class VoxelGridHeader(ctypes.Structure):
    """Header of every voxel grid sample (128 bytes, alignment 8).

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
        # [n_x, n_y, n_z]; payload index (ix * n_y + iy) * n_z + iz.
        ("dims", ctypes.c_uint32 * 3),
        # n_x * n_y * n_z.
        ("number_of_elements", ctypes.c_uint32),
        # Sensor-frame corner of voxel (0, 0, 0): its smallest x, y, z, m.
        ("origin_m", ctypes.c_float * 3),
        # Edge of the cubic voxels, m.
        ("voxel_m", ctypes.c_float),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::VoxelGridHeader"

    @property
    def shape(self) -> tuple[int, int, int]:
        """`(n_x, n_y, n_z)`, the shape of the payload grid."""
        n_x, n_y, n_z = self.dims
        return (n_x, n_y, n_z)


def voxel_centres_m(
    header: VoxelGridHeader,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Sensor-frame voxel centres along x, y and z, m: `origin_m + (i + 0.5) * voxel_m`."""
    x, y, z = (
        header.origin_m[axis] + (np.arange(count, dtype=np.float64) + 0.5) * header.voxel_m
        for axis, count in enumerate(header.shape)
    )
    return x, y, z


def voxel_cube(header: VoxelGridHeader, values: npt.ArrayLike) -> npt.NDArray[np.float32]:
    """The payload (float32, number_of_elements values) as an array of shape (n_x, n_y, n_z),
    indexed [ix, iy, iz]. Copies nothing when `values` already is float32."""
    if header.magic != MAGIC or header.version != VERSION:
        raise ValueError(
            f"not a voxel grid header: magic {header.magic:#x}, version {header.version}"
        )
    cube = np.asarray(values, dtype=np.float32)
    n_x, n_y, n_z = header.shape
    if cube.size != n_x * n_y * n_z or header.number_of_elements != cube.size:
        raise ValueError(
            f"{cube.size} values, number_of_elements {header.number_of_elements}; "
            f"dims {list(header.shape)} hold {n_x * n_y * n_z}"
        )
    return cube.reshape(n_x, n_y, n_z)


class VoxelGrid(NamedTuple):
    """One voxel grid: its header and its values, shape (n_x, n_y, n_z), indexed [ix, iy, iz]."""

    header: VoxelGridHeader
    data: npt.NDArray[np.float32]

    # The axes of `data`, in order (the names of `axes()`).
    AXES = ("x_m", "y_m", "z_m")

    def axes(self) -> dict[str, npt.NDArray[np.float64]]:
        """The voxel centres along each axis of `data`, m, sensor frame (x right, y boresight,
        z up)."""
        return dict(zip(self.AXES, voxel_centres_m(self.header)))


def voxel_grid(header: VoxelGridHeader, values: npt.ArrayLike) -> VoxelGrid:
    """A checked `VoxelGrid` of a header and its payload values (no copy when float32)."""
    return VoxelGrid(header, voxel_cube(header, values))
