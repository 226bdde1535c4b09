//! The fused 3D scene published at every keyframe window (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/scene`: payload `[f32]` (the window's voxel
//! grids warped into the reference keyframe's sensor frame and fused: the fused level, the
//! occupancy, the frames observing and agreeing on each voxel, then the depth map), user header
//! [`SceneHeader`]; an event service of the same name is notified once per scene. QoS as the
//! window's ([`crate::window::QOS`]): one scene per keyframe, 2 MiB with the default grid.

use crate::radio_frame::{FrameStamp, OutputQos};
use crate::voxel_grid::VoxelGridHeader;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RASS".
pub const MAGIC: u32 = 0x5241_5353;
pub const VERSION: u32 = 1;

/// Service name suffix; the full name is `<prefix>/scene`.
pub const SCENE_SERVICE: &str = "scene";

/// The scene's QoS: the window's (one sample per keyframe, several MiB).
pub const QOS: OutputQos = crate::window::QOS;

/// The payload's sections, in order; each voxel section holds `dims[0] * dims[1] * dims[2]`
/// values in the voxel grid's index order, the depth map `depth_dims[0] * depth_dims[1]`.
pub mod section {
    /// Z_r, the fused level: dB over each frame's noise, 0 where no frame contributed.
    pub const LEVEL_DB: usize = 0;
    /// 1.0 where occupied (fused level >= `occupied_db` with the frames' consensus), else 0.0.
    pub const OCCUPIED: usize = 1;
    /// Frames of the fusion whose grid holds the voxel's centre (0 to `frames`).
    pub const OBSERVING: usize = 2;
    /// Of those, the frames with a voxel at `occupied_db` or more splatting onto it.
    pub const AGREEING: usize = 3;
    /// Voxel sections before the depth map.
    pub const VOXEL_SECTIONS: usize = 4;
}

crate::described_struct! {
    #[type_name("rascene::SceneHeader")]
    /// The header of every scene. 192 bytes, alignment 8, field order fixed. Bytes 8..96 are the
    /// reference (newest) keyframe's radio frame fields, at the radio frame header's offsets.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct SceneHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The reference keyframe's radio frame stamp: the scene is in its sensor frame, at its
        /// time; its pose G_r places the scene in the world.
        pub stamp: FrameStamp,
        /// The voxel grid: [n_x, n_y, n_z]; voxel index (ix * n_y + iy) * n_z + iz.
        pub dims: [u32; 3],
        /// Payload values: 4 * n_x * n_y * n_z + depth_dims[0] * depth_dims[1].
        pub number_of_elements: u32,
        /// Corner of voxel (0, 0, 0) in the reference's sensor frame, m.
        pub origin_m: [f32; 3],
        /// Edge of the cubic voxels, m.
        pub voxel_m: f32,
        /// The depth map: [n_azimuth, n_elevation]; ray index e * n_azimuth + a.
        pub depth_dims: [u32; 2],
        /// Azimuth of ray column 0 and the step between columns, deg.
        pub depth_azimuth_deg: [f32; 2],
        /// Elevation of ray row 0 and the step between rows, deg.
        pub depth_elevation_deg: [f32; 2],
        /// Keyframes fused, 1 to `window_frames`.
        pub frames: u32,
        /// Keyframes in the window the scene was fused from.
        pub window_frames: u32,
        /// Bit s set: the window's slot s (0 the oldest) was fused. A keyframe whose pose, or
        /// the reference's, is not valid cannot be carried into the reference frame and is left
        /// out; the reference is always fused.
        pub fused_slots: u32,
        /// Voxels occupied.
        pub occupied_voxels: u32,
        /// `[outputs.scene] occupied_db` in force.
        pub occupied_db: f32,
        /// `[outputs.scene] min_agreement` in force.
        pub min_agreement: f32,
        /// `[outputs.scene] min_range_m` in force.
        pub min_range_m: f32,
        /// Time the fusion took, microseconds.
        pub fusion_us: u32,
        /// Windows since start that came while the fusion was still busy and were not fused
        /// (cumulative).
        pub windows_skipped: u64,
    }
}

impl Default for SceneHeader {
    fn default() -> Self {
        SceneHeader {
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
            frames: 0,
            window_frames: 0,
            fused_slots: 0,
            occupied_voxels: 0,
            occupied_db: 0.0,
            min_agreement: 0.0,
            min_range_m: 0.0,
            fusion_us: 0,
            windows_skipped: 0,
        }
    }
}

impl SceneHeader {
    /// Voxels of the grid.
    pub fn voxels(&self) -> usize {
        self.dims.iter().map(|&n| n as usize).product()
    }

    /// Rays of the depth map.
    pub fn rays(&self) -> usize {
        self.depth_dims.iter().map(|&n| n as usize).product()
    }

    /// Payload values of a scene of this shape.
    pub fn payload_len(&self) -> usize {
        section::VOXEL_SECTIONS * self.voxels() + self.rays()
    }

    /// The values of voxel section `s` ([`section`]) of a payload.
    pub fn voxel_section<'a>(&self, payload: &'a [f32], s: usize) -> &'a [f32] {
        assert!(s < section::VOXEL_SECTIONS, "voxel section {s}");
        &payload[s * self.voxels()..][..self.voxels()]
    }

    /// The depth map of a payload, m, NaN where a ray meets no occupied voxel.
    pub fn depth_map<'a>(&self, payload: &'a [f32]) -> &'a [f32] {
        &payload[section::VOXEL_SECTIONS * self.voxels()..][..self.rays()]
    }

    /// The scene's voxel grid as the voxel grid's own header describes it (index, voxel, centre,
    /// containing voxel), in the reference keyframe's sensor frame.
    pub fn grid(&self) -> VoxelGridHeader {
        VoxelGridHeader::of_grid(self.stamp, self.dims, self.origin_m, self.voxel_m)
    }

    /// Azimuth and elevation (deg) of ray (a, e) of the depth map.
    pub fn ray_direction_deg(&self, a: usize, e: usize) -> (f32, f32) {
        let [a0, da] = self.depth_azimuth_deg;
        let [e0, de] = self.depth_elevation_deg;
        (a0 + a as f32 * da, e0 + e as f32 * de)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<SceneHeader>(), 192);
        assert_eq!(align_of::<SceneHeader>(), 8);
        let offsets = [
            (offset_of!(SceneHeader, stamp), 8),
            (offset_of!(SceneHeader, dims), 96),
            (offset_of!(SceneHeader, number_of_elements), 108),
            (offset_of!(SceneHeader, origin_m), 112),
            (offset_of!(SceneHeader, voxel_m), 124),
            (offset_of!(SceneHeader, depth_dims), 128),
            (offset_of!(SceneHeader, depth_azimuth_deg), 136),
            (offset_of!(SceneHeader, depth_elevation_deg), 144),
            (offset_of!(SceneHeader, frames), 152),
            (offset_of!(SceneHeader, window_frames), 156),
            (offset_of!(SceneHeader, fused_slots), 160),
            (offset_of!(SceneHeader, occupied_voxels), 164),
            (offset_of!(SceneHeader, occupied_db), 168),
            (offset_of!(SceneHeader, min_agreement), 172),
            (offset_of!(SceneHeader, min_range_m), 176),
            (offset_of!(SceneHeader, fusion_us), 180),
            (offset_of!(SceneHeader, windows_skipped), 184),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_name_is_the_cross_language_one() {
        // SAFETY: type_name only returns the static string given to the derive.
        let name = unsafe { <SceneHeader as iceoryx2::prelude::ZeroCopySend>::type_name() };
        assert_eq!(name, "rascene::SceneHeader");
    }

    #[test]
    fn sections_and_rays_are_where_the_header_says() {
        let h = SceneHeader {
            dims: [2, 3, 4],
            depth_dims: [5, 3],
            depth_azimuth_deg: [-60.0, 30.0],
            depth_elevation_deg: [-30.0, 30.0],
            ..Default::default()
        };
        let payload: Vec<f32> = (0..h.payload_len()).map(|i| i as f32).collect();
        assert_eq!(h.payload_len(), 4 * 24 + 15);
        assert_eq!(h.voxel_section(&payload, section::OCCUPIED)[0], 24.0);
        assert_eq!(h.voxel_section(&payload, section::AGREEING)[23], 95.0);
        assert_eq!(h.depth_map(&payload), &payload[96..]);
        assert_eq!(h.ray_direction_deg(4, 1), (60.0, 0.0));
    }
}
