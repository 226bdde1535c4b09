"""The fused 3D scene `rascened` publishes on `<prefix>/scene` at every keyframe window.

Each window's voxel grids are carried into the newest keyframe's sensor frame (the reference r,
whose stamp the header carries) and fused there (the seed's warping W and fusion A, classical:
`dsp/src/fusion.rs`). The payload is one f32 slice of four voxel sections, each in the voxel
grid's index order, then the depth map. The layout must stay byte-identical to the
`#[repr(C)]` Rust struct (`proto/src/scene.rs`; documented in `proto/MESSAGES.md`).
"""

import ctypes
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

MAGIC = 0x52415353  # ASCII "RASS" as a big-endian u32
VERSION = 1
VOXEL_SECTIONS = 4


def scene_service_name(prefix: str = "rascene") -> str:
    """Name of both the publish-subscribe and the event service for `prefix`."""
    return f"{prefix}/scene"


class SceneHeader(ctypes.Structure):
    """The iceoryx2 user header of every scene sample (192 bytes, alignment 8)."""

    _fields_ = [
        ("magic", ctypes.c_uint32),
        ("version", ctypes.c_uint32),
        # The reference (newest) keyframe's radio frame fields: the scene's frame and time.
        ("sequence", ctypes.c_uint64),
        ("hw_timestamp_ns", ctypes.c_uint64),
        ("sys_timestamp_ns", ctypes.c_uint64),
        ("flags", ctypes.c_uint64),
        ("position_m", ctypes.c_double * 3),
        ("orientation_xyzw", ctypes.c_double * 4),
        # The voxel grid, in the reference's sensor frame.
        ("dims", ctypes.c_uint32 * 3),
        ("number_of_elements", ctypes.c_uint32),
        ("origin_m", ctypes.c_float * 3),
        ("voxel_m", ctypes.c_float),
        # The depth map: [n_azimuth, n_elevation], (first, step) in deg.
        ("depth_dims", ctypes.c_uint32 * 2),
        ("depth_azimuth_deg", ctypes.c_float * 2),
        ("depth_elevation_deg", ctypes.c_float * 2),
        ("frames", ctypes.c_uint32),
        ("window_frames", ctypes.c_uint32),
        ("fused_slots", ctypes.c_uint32),
        ("occupied_voxels", ctypes.c_uint32),
        ("occupied_db", ctypes.c_float),
        ("min_agreement", ctypes.c_float),
        ("min_range_m", ctypes.c_float),
        ("fusion_us", ctypes.c_uint32),
        ("windows_skipped", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        """The iceoryx2 type name; it must equal the Rust `#[type_name(...)]`."""
        return "rascene::SceneHeader"

    def voxels(self) -> int:
        return int(self.dims[0]) * int(self.dims[1]) * int(self.dims[2])

    def rays(self) -> int:
        return int(self.depth_dims[0]) * int(self.depth_dims[1])


class Scene(NamedTuple):
    """One fused scene, in the reference keyframe's sensor frame.

    `level_db`, `occupied`, `observing`, `agreeing`: shape (n_x, n_y, n_z); `level_db` the fused
    level in dB over each frame's noise (0 where nothing contributed), `occupied` bool,
    `observing` the frames whose grid holds the voxel, `agreeing` those of them that saw it at
    `occupied_db` or more. `depth_m`: shape (n_elevation, n_azimuth), the range of the first
    occupied surface along each ray, NaN where there is none."""

    header: SceneHeader
    level_db: npt.NDArray[np.float32]
    occupied: npt.NDArray[np.bool_]
    observing: npt.NDArray[np.uint8]
    agreeing: npt.NDArray[np.uint8]
    depth_m: npt.NDArray[np.float32]

    def voxel_centres(self) -> tuple[npt.NDArray[np.float64], ...]:
        """The x, y, z of the voxel centres along each axis, m (reference sensor frame)."""
        h = self.header
        return tuple(
            h.origin_m[k] + (np.arange(h.dims[k], dtype=np.float64) + 0.5) * h.voxel_m
            for k in range(3)
        )

    def ray_angles_deg(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The azimuths (columns) and elevations (rows) of the depth map's rays, deg."""
        h = self.header
        azimuth = h.depth_azimuth_deg[0] + h.depth_azimuth_deg[1] * np.arange(h.depth_dims[0])
        elevation = h.depth_elevation_deg[0] + h.depth_elevation_deg[1] * np.arange(h.depth_dims[1])
        return azimuth.astype(np.float64), elevation.astype(np.float64)

    def occupied_points(self) -> npt.NDArray[np.float64]:
        """The centres of the occupied voxels, shape (n, 3), m."""
        x, y, z = self.voxel_centres()
        i, j, k = np.nonzero(self.occupied)
        return np.stack([x[i], y[j], z[k]], axis=1)


def scene(header: SceneHeader, values: npt.NDArray[np.float32]) -> Scene:
    """A checked `Scene` of a header and its payload values."""
    if header.magic != MAGIC or header.version != VERSION:
        raise ValueError(f"not a scene header: magic {header.magic:#x}, version {header.version}")
    voxels, rays = header.voxels(), header.rays()
    expected = VOXEL_SECTIONS * voxels + rays
    if values.size != expected or header.number_of_elements != expected:
        raise ValueError(
            f"{values.size} values (header: {header.number_of_elements}), but a scene of "
            f"{tuple(header.dims)} voxels and {tuple(header.depth_dims)} rays has {expected}"
        )
    shape = tuple(int(n) for n in header.dims)

    def section(s: int) -> npt.NDArray[np.float32]:
        return values[s * voxels : (s + 1) * voxels].reshape(shape)

    depth = values[VOXEL_SECTIONS * voxels :].reshape(int(header.depth_dims[1]), int(header.depth_dims[0]))
    return Scene(
        header,
        section(0),
        section(1) != 0.0,
        section(2).astype(np.uint8),
        section(3).astype(np.uint8),
        depth,
    )
