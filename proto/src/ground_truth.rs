//! Ground truth of a dataset's keyframe (documented in `proto/RECORDING.md`, "Datasets").
//!
//! Not a service: a dataset's recording carries one message per keyframe on its topic
//! `ground_truth`, in the keyframe's sensor frame at its time. The payload is `[f32]`: the depth
//! map over the depth rays (m, NaN where a ray has no surface or no return), the occupancy of
//! the voxel grid (1.0 or 0.0, in the voxel grid's index order), then the LiDAR's points
//! (x, y, z, m) inside the field of view. The grid and the rays are the scene's
//! (`<prefix>/scene`), so the fused scene and its truth compare value for value.

use crate::radio_frame::FrameStamp;
use crate::voxel_grid::VoxelGridHeader;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RAST".
pub const MAGIC: u32 = 0x5241_5354;
pub const VERSION: u32 = 1;

/// The topic in a dataset's recording (`<prefix>/ground_truth`).
pub const GROUND_TRUTH_TOPIC: &str = "ground_truth";
/// Its MCAP schema name (schema encoding `rascene.layout+json`, as the native channels').
pub const SCHEMA_NAME: &str = "rascene.GroundTruth";

/// What the depth map and the occupancy were computed from ([`GroundTruthHeader::source`]).
pub mod source {
    /// The simulated scene's exact geometry: the first surface along each ray (glass
    /// included), the visible surfaces voxelised. The points are the simulated LiDAR's.
    pub const SCENE_GEOMETRY: u32 = 1;
    /// A LiDAR's points: each ray's nearest point within its cell, the points voxelised.
    pub const LIDAR: u32 = 2;
}

crate::described_struct! {
    #[type_name("rascene::GroundTruthHeader")]
    /// The header of every ground-truth message. 168 bytes, alignment 8, field order fixed.
    /// Bytes 8..96 are the keyframe's radio frame fields, at the radio frame header's offsets;
    /// with [`source::SCENE_GEOMETRY`] the pose is the true one (the simulator's), which the
    /// frame's may only estimate; with [`source::LIDAR`] it is the keyframe's own.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GroundTruthHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The keyframe's stamp (its `sequence` joins the truth to the window whose reference it
        /// is) with the sensor pose in the world (see above).
        pub stamp: FrameStamp,
        /// The voxel grid: [n_x, n_y, n_z]; voxel index (ix * n_y + iy) * n_z + iz.
        pub dims: [u32; 3],
        /// Payload values: depth rays + voxels + 3 * points.
        pub number_of_elements: u32,
        /// Corner of voxel (0, 0, 0) in the keyframe's sensor frame, m.
        pub origin_m: [f32; 3],
        /// Edge of the cubic voxels, m.
        pub voxel_m: f32,
        /// The depth map: [n_azimuth, n_elevation]; ray index e * n_azimuth + a.
        pub depth_dims: [u32; 2],
        /// Azimuth of ray column 0 and the step between columns, deg.
        pub depth_azimuth_deg: [f32; 2],
        /// Elevation of ray row 0 and the step between rows, deg.
        pub depth_elevation_deg: [f32; 2],
        /// LiDAR points in the payload.
        pub points: u32,
        /// Voxels occupied.
        pub occupied_voxels: u32,
        /// What the depth map and the occupancy come from ([`source`]).
        pub source: u32,
        /// Rays of the depth map with a surface.
        pub depth_valid: u32,
    }
}

impl Default for GroundTruthHeader {
    fn default() -> Self {
        GroundTruthHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            dims: [0; 3],
            number_of_elements: 0,
            origin_m: [0.0; 3],
            voxel_m: 0.0,
            depth_dims: [0; 2],
            depth_azimuth_deg: [0.0; 2],
            depth_elevation_deg: [0.0; 2],
            points: 0,
            occupied_voxels: 0,
            source: 0,
            depth_valid: 0,
        }
    }
}

impl GroundTruthHeader {
    /// Voxels of the grid.
    pub fn voxels(&self) -> usize {
        self.dims.iter().map(|&n| n as usize).product()
    }

    /// Rays of the depth map.
    pub fn rays(&self) -> usize {
        self.depth_dims.iter().map(|&n| n as usize).product()
    }

    /// Payload values of a message of this shape.
    pub fn payload_len(&self) -> usize {
        self.rays() + self.voxels() + 3 * self.points as usize
    }

    /// The depth map of a payload, m, NaN where the ray has no surface.
    pub fn depth_map<'a>(&self, payload: &'a [f32]) -> &'a [f32] {
        &payload[..self.rays()]
    }

    /// The occupancy of a payload, 1.0 or 0.0 per voxel.
    pub fn occupancy<'a>(&self, payload: &'a [f32]) -> &'a [f32] {
        &payload[self.rays()..][..self.voxels()]
    }

    /// The LiDAR points of a payload, sensor frame, m.
    pub fn points<'a>(&self, payload: &'a [f32]) -> &'a [[f32; 3]] {
        bytemuck::cast_slice(&payload[self.rays() + self.voxels()..][..3 * self.points as usize])
    }

    /// The voxel grid as the voxel grid's own header describes it, in the keyframe's frame.
    pub fn grid(&self) -> VoxelGridHeader {
        VoxelGridHeader::of_grid(self.stamp, self.dims, self.origin_m, self.voxel_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Described;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<GroundTruthHeader>(), 168);
        assert_eq!(align_of::<GroundTruthHeader>(), 8);
        let offsets = [
            (offset_of!(GroundTruthHeader, stamp), 8),
            (offset_of!(GroundTruthHeader, dims), 96),
            (offset_of!(GroundTruthHeader, number_of_elements), 108),
            (offset_of!(GroundTruthHeader, origin_m), 112),
            (offset_of!(GroundTruthHeader, voxel_m), 124),
            (offset_of!(GroundTruthHeader, depth_dims), 128),
            (offset_of!(GroundTruthHeader, depth_azimuth_deg), 136),
            (offset_of!(GroundTruthHeader, depth_elevation_deg), 144),
            (offset_of!(GroundTruthHeader, points), 152),
            (offset_of!(GroundTruthHeader, occupied_voxels), 156),
            (offset_of!(GroundTruthHeader, source), 160),
            (offset_of!(GroundTruthHeader, depth_valid), 164),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
        GroundTruthHeader::layout().check_tiles().unwrap();
    }

    #[test]
    fn the_sections_lie_where_the_header_says() {
        let header = GroundTruthHeader { dims: [2, 2, 1], depth_dims: [3, 1], points: 2, ..Default::default() };
        let payload: Vec<f32> = (0..header.payload_len()).map(|i| i as f32).collect();
        assert_eq!(payload.len(), 3 + 4 + 6);
        assert_eq!(header.depth_map(&payload), &[0.0, 1.0, 2.0]);
        assert_eq!(header.occupancy(&payload), &[3.0, 4.0, 5.0, 6.0]);
        assert_eq!(header.points(&payload), &[[7.0, 8.0, 9.0], [10.0, 11.0, 12.0]]);
    }
}
