//! The voxel grid published per sensing frame (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/voxel_grid`: payload `[f32]` (the radio frame
//! resampled onto a Cartesian grid in the sensor frame, linear amplitude), user header
//! [`VoxelGridHeader`]; an event service of the same name is notified once per frame. Same QoS
//! as the radio frame ([`crate::radio_frame::qos`]).

use crate::radio_frame::FrameStamp;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RASV".
pub const MAGIC: u32 = 0x5241_5356;
pub const VERSION: u32 = 1;

/// Service name suffix; the full name is `<prefix>/voxel_grid`.
pub const VOXEL_GRID_SERVICE: &str = "voxel_grid";

crate::described_struct! {
    #[type_name("rascene::VoxelGridHeader")]
    /// The header of every voxel grid. 128 bytes, alignment 8, field order fixed. Bytes 8..96
    /// (sequence to orientation) are the radio frame's, at the same offsets.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct VoxelGridHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The radio frame's stamp (sequence, timestamps, flags, pose), copied from its header.
        pub stamp: FrameStamp,
        /// [n_x, n_y, n_z]; payload index (ix * n_y + iy) * n_z + iz.
        pub dims: [u32; 3],
        /// n_x * n_y * n_z.
        pub number_of_elements: u32,
        /// Sensor-frame corner of voxel (0, 0, 0) (its smallest x, y, z), m.
        pub origin_m: [f32; 3],
        /// Edge of the cubic voxels, m. Voxel (ix, iy, iz) has its centre at
        /// origin_m + (i + 0.5) * voxel_m on each axis.
        pub voxel_m: f32,
    }
}

impl Default for VoxelGridHeader {
    fn default() -> Self {
        VoxelGridHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            dims: [0; 3],
            number_of_elements: 0,
            origin_m: [0.0; 3],
            voxel_m: 0.0,
        }
    }
}

impl VoxelGridHeader {
    /// The description of a grid of `dims` cubic voxels of edge `voxel_m` from corner `origin_m`
    /// (index, voxel, centre, containing voxel), as the scene and its ground truth carry it.
    pub fn of_grid(stamp: FrameStamp, dims: [u32; 3], origin_m: [f32; 3], voxel_m: f32) -> VoxelGridHeader {
        let voxels: usize = dims.iter().map(|&n| n as usize).product();
        VoxelGridHeader {
            stamp,
            dims,
            number_of_elements: voxels as u32,
            origin_m,
            voxel_m,
            ..VoxelGridHeader::default()
        }
    }

    /// Payload index of voxel (ix, iy, iz).
    pub fn index(&self, ix: usize, iy: usize, iz: usize) -> usize {
        (ix * self.dims[1] as usize + iy) * self.dims[2] as usize + iz
    }

    /// (ix, iy, iz) of payload index `i`.
    pub fn voxel(&self, i: usize) -> (usize, usize, usize) {
        let n_y = self.dims[1] as usize;
        let n_z = self.dims[2] as usize;
        (i / (n_y * n_z), (i / n_z) % n_y, i % n_z)
    }

    /// Sensor-frame centre of voxel (ix, iy, iz), m.
    pub fn centre_m(&self, ix: usize, iy: usize, iz: usize) -> [f32; 3] {
        let c = |axis: usize, i: usize| self.origin_m[axis] + (i as f32 + 0.5) * self.voxel_m;
        [c(0, ix), c(1, iy), c(2, iz)]
    }

    /// The voxel containing sensor-frame point `p` (m), if the grid does.
    pub fn voxel_containing(&self, p: [f32; 3]) -> Option<(usize, usize, usize)> {
        let mut out = [0usize; 3];
        for axis in 0..3 {
            let f = ((p[axis] - self.origin_m[axis]) / self.voxel_m).floor();
            if !(f >= 0.0 && f < self.dims[axis] as f32) {
                return None;
            }
            out[axis] = f as usize;
        }
        Some((out[0], out[1], out[2]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<VoxelGridHeader>(), 128);
        assert_eq!(align_of::<VoxelGridHeader>(), 8);
        let offsets = [
            (offset_of!(VoxelGridHeader, magic), 0),
            (offset_of!(VoxelGridHeader, version), 4),
            (offset_of!(VoxelGridHeader, stamp), 8),
            (offset_of!(VoxelGridHeader, dims), 96),
            (offset_of!(VoxelGridHeader, number_of_elements), 108),
            (offset_of!(VoxelGridHeader, origin_m), 112),
            (offset_of!(VoxelGridHeader, voxel_m), 124),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_name_is_the_cross_language_one() {
        // SAFETY: type_name only returns the static string given to the derive.
        let name = unsafe { <VoxelGridHeader as iceoryx2::prelude::ZeroCopySend>::type_name() };
        assert_eq!(name, "rascene::VoxelGridHeader");
    }

    #[test]
    fn index_voxel_and_centre_agree() {
        let h =
            VoxelGridHeader { dims: [64, 64, 32], origin_m: [-3.84, 0.0, -1.92], voxel_m: 0.12, ..Default::default() };
        let i = h.index(40, 25, 20);
        assert_eq!(i, (40 * 64 + 25) * 32 + 20);
        assert_eq!(h.voxel(i), (40, 25, 20));
        let c = h.centre_m(40, 25, 20);
        assert!((c[0] - 1.02).abs() < 1e-5 && (c[1] - 3.06).abs() < 1e-5 && (c[2] - 0.54).abs() < 1e-5, "{c:?}");
        assert_eq!(h.voxel_containing(c), Some((40, 25, 20)));
        assert_eq!(h.voxel_containing([1.0, 3.0, 0.5]), Some((40, 25, 20)));
        assert_eq!(h.voxel_containing([0.0, -0.01, 0.0]), None);
        assert_eq!(h.voxel_containing([3.85, 1.0, 0.0]), None);
    }
}
