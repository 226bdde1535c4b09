//! The ground truth of a keyframe (`rascene_proto::ground_truth`): from a simulated scene's
//! geometry, or from a LiDAR's points.

use rascene_dsp::fusion::FusionConfig;
use rascene_dsp::voxel_grid::VoxelGridConfig;
use rascene_hwsim::ground_truth::{depth_map, lidar_scan, visible_occupancy, FieldOfView, LidarModel};
use rascene_hwsim::scene::Scene;
use rascene_proto::geometry::spherical;
use rascene_proto::ground_truth::{source, GroundTruthHeader};
use rascene_proto::radio_frame::{FrameStamp, FLAG_POSE_VALID};
use rascene_proto::voxel_grid::VoxelGridHeader;
use rascene_proto::window::WindowHeader;

use crate::{f32_values, native_header, DatasetError};

/// Where the truth is laid out: the fused scene's voxel grid and depth rays.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthLayout {
    pub dims: [u32; 3],
    pub origin_m: [f32; 3],
    pub voxel_m: f32,
    /// [first, step, count] in degrees, as `[outputs.scene] depth_azimuth_deg`.
    pub azimuth_deg: [f64; 3],
    pub elevation_deg: [f64; 3],
}

impl TruthLayout {
    /// The layout of the scene fused from `window` (its voxel grid) with `fusion`'s rays.
    pub fn of_window(window: &WindowHeader, fusion: &FusionConfig) -> Result<TruthLayout, DatasetError> {
        let grid = window_grid(window)?;
        Ok(TruthLayout {
            dims: grid.dims,
            origin_m: grid.origin_m.map(|o| o as f32),
            voxel_m: grid.voxel_m as f32,
            azimuth_deg: fusion.depth_azimuth_deg,
            elevation_deg: fusion.depth_elevation_deg,
        })
    }

    pub fn grid(&self) -> VoxelGridHeader {
        VoxelGridHeader::of_grid(FrameStamp::default(), self.dims, self.origin_m, self.voxel_m)
    }

    pub fn voxels(&self) -> usize {
        self.dims.iter().map(|&n| n as usize).product()
    }

    pub fn ray_dims(&self) -> [usize; 2] {
        [self.azimuth_deg[2] as usize, self.elevation_deg[2] as usize]
    }

    /// The rays as a field of view (the ray cast's grid): one step on both axes.
    fn field_of_view(&self) -> Result<FieldOfView, DatasetError> {
        let [a0, da, na] = self.azimuth_deg;
        let [e0, de, ne] = self.elevation_deg;
        if (da - de).abs() > 1e-9 {
            return Err(DatasetError::Invalid(format!(
                "the depth rays step {da} deg in azimuth and {de} deg in elevation: the ground truth casts one grid, \
                 so outputs.scene.depth_azimuth_deg and depth_elevation_deg must step alike"
            )));
        }
        Ok(FieldOfView {
            azimuth_deg: [a0, a0 + da * (na - 1.0)],
            elevation_deg: [e0, e0 + de * (ne - 1.0)],
            resolution_deg: da,
        })
    }

    /// The truth message of a depth map (NaN: no surface), an occupancy (1.0 or 0.0 per voxel)
    /// and points on this layout.
    pub fn truth(
        &self,
        stamp: FrameStamp,
        source: u32,
        depth: &[f32],
        occupancy: &[f32],
        points: &[[f32; 3]],
    ) -> Result<Truth, DatasetError> {
        let [na, ne] = self.ray_dims();
        if depth.len() != na * ne || occupancy.len() != self.voxels() {
            return Err(DatasetError::Invalid(format!(
                "a truth of {} rays and {} voxels on a layout of {} rays and {} voxels",
                depth.len(),
                occupancy.len(),
                na * ne,
                self.voxels()
            )));
        }
        let mut header = self.header(stamp, source);
        header.points = points.len() as u32;
        header.depth_valid = depth.iter().filter(|d| d.is_finite()).count() as u32;
        header.occupied_voxels = occupancy.iter().filter(|&&o| o == 1.0).count() as u32;
        let mut payload = Vec::with_capacity(header.payload_len());
        payload.extend_from_slice(depth);
        payload.extend_from_slice(occupancy);
        payload.extend(points.iter().flatten());
        header.number_of_elements = payload.len() as u32;
        Ok(Truth { header, payload })
    }

    fn header(&self, stamp: FrameStamp, source: u32) -> GroundTruthHeader {
        let [na, ne] = self.ray_dims();
        GroundTruthHeader {
            stamp,
            dims: self.dims,
            origin_m: self.origin_m,
            voxel_m: self.voxel_m,
            depth_dims: [na as u32, ne as u32],
            depth_azimuth_deg: [self.azimuth_deg[0] as f32, self.azimuth_deg[1] as f32],
            depth_elevation_deg: [self.elevation_deg[0] as f32, self.elevation_deg[1] as f32],
            source,
            ..GroundTruthHeader::default()
        }
    }

    /// The ray (index e * n_azimuth + a) whose cell holds direction (azimuth, elevation), deg.
    fn ray_of(&self, azimuth_deg: f64, elevation_deg: f64) -> Option<usize> {
        let [na, ne] = self.ray_dims();
        let a = ((azimuth_deg - self.azimuth_deg[0]) / self.azimuth_deg[1]).round();
        let e = ((elevation_deg - self.elevation_deg[0]) / self.elevation_deg[1]).round();
        (a >= 0.0 && e >= 0.0 && (a as usize) < na && (e as usize) < ne).then(|| e as usize * na + a as usize)
    }
}

/// The voxel grid a window holds (its axes are voxel centres).
pub fn window_grid(window: &WindowHeader) -> Result<VoxelGridConfig, DatasetError> {
    if window.content != rascene_proto::window::CONTENT_VOXEL_GRID {
        return Err(DatasetError::Invalid(
            "the recording's windows hold radio frames; the scene fuses voxel grids ([outputs.window] content)".into(),
        ));
    }
    // The header's axes are f32; the daemon's grid is the configuration's decimals in f64. Read
    // back as the decimals they print as, they are that grid bit for bit, and a fusion here
    // reproduces the daemon's (the last voxel's edge and the rays' marching depend on it).
    let decimal = |x: f64| -> f64 { (x as f32).to_string().parse().expect("a float prints as a float") };
    let step = decimal(window.axis_step[0] as f64);
    Ok(VoxelGridConfig {
        enabled: true,
        dims: window.dims,
        voxel_m: step,
        origin_m: window.axis_start.map(|s| decimal(decimal(s as f64) - step / 2.0)),
    })
}

/// A keyframe's ground truth: its header and payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub header: GroundTruthHeader,
    pub payload: Vec<f32>,
}

impl Truth {
    /// The message as recorded: header then payload, little-endian.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = bytemuck::bytes_of(&self.header).to_vec();
        bytes.extend_from_slice(bytemuck::cast_slice(&self.payload));
        bytes
    }

    /// A recorded message, checked against its header.
    pub fn from_bytes(data: &[u8]) -> Result<Truth, DatasetError> {
        let size = std::mem::size_of::<GroundTruthHeader>();
        let bad = |what: String| DatasetError::Invalid(format!("a ground-truth message: {what}"));
        let Some(header) = native_header::<GroundTruthHeader>(data) else {
            return Err(bad(format!("{} bytes, shorter than its {size}-byte header", data.len())));
        };
        if (header.magic, header.version) != (rascene_proto::ground_truth::MAGIC, rascene_proto::ground_truth::VERSION)
        {
            return Err(bad(format!("magic {:#x} version {}", header.magic, header.version)));
        }
        let values = (data.len() - size) / 4;
        if values != header.payload_len() || values != header.number_of_elements as usize {
            return Err(bad(format!(
                "{values} payload values where its header describes {} (number_of_elements {})",
                header.payload_len(),
                header.number_of_elements
            )));
        }
        Ok(Truth { header, payload: f32_values(&data[size..]) })
    }
}

/// The truth of the keyframe stamped `stamp` in the simulated `scene`: at the frame's board time
/// the true pose, the first surface along each depth ray, the visible surfaces voxelised, and an
/// OS0-128's scan from the sensor's place cropped to the rays' field of view.
pub fn from_scene(scene: &Scene, stamp: &FrameStamp, layout: &TruthLayout) -> Result<Truth, DatasetError> {
    let fov = layout.field_of_view()?;
    let pose = scene.sensor_pose_at(stamp.hw_timestamp_ns as f64 * 1e-9);
    let depth = depth_map(scene, &pose, &fov);
    let occupied = visible_occupancy(scene, &pose, &fov, &layout.grid());
    let points = lidar_scan(scene, &pose, &LidarModel::os0_128(), &fov);
    let true_stamp = FrameStamp {
        position_m: pose.position_m.into(),
        orientation_xyzw: pose.orientation_xyzw(),
        flags: stamp.flags | FLAG_POSE_VALID,
        ..*stamp
    };
    // The ray cast reports a ray that leaves the scene as infinity; the message's "no surface"
    // is NaN, as the scene's depth map.
    let depth: Vec<f32> = depth.depth_m.iter().map(|&d| if d.is_finite() { d } else { f32::NAN }).collect();
    let occupancy: Vec<f32> = occupied.iter().map(|&o| f32::from(o)).collect();
    layout.truth(true_stamp, source::SCENE_GEOMETRY, &depth, &occupancy, &points)
}

/// The truth a LiDAR gives, from its points in the keyframe's sensor frame: each depth ray the
/// range of the nearest point within its cell (NaN where none fell), the occupancy the points'
/// voxels. `stamp` carries the true pose.
pub fn from_points(points: &[[f32; 3]], stamp: &FrameStamp, layout: &TruthLayout) -> Result<Truth, DatasetError> {
    let [na, ne] = layout.ray_dims();
    let grid = layout.grid();
    let mut depth = vec![f32::NAN; na * ne];
    let mut occupied = vec![0.0f32; layout.voxels()];
    let mut kept = Vec::with_capacity(points.len());
    for &p in points {
        let (range, azimuth, elevation) = spherical(p.map(f64::from));
        let Some(ray) = layout.ray_of(azimuth.to_degrees(), elevation.to_degrees()) else { continue };
        kept.push(p);
        let range = range as f32;
        if depth[ray].is_nan() || range < depth[ray] {
            depth[ray] = range;
        }
        if let Some((ix, iy, iz)) = grid.voxel_containing(p) {
            occupied[grid.index(ix, iy, iz)] = 1.0;
        }
    }
    layout.truth(*stamp, source::LIDAR, &depth, &occupied, &kept)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rascene_hwsim::scene::Scene;

    fn layout() -> TruthLayout {
        let fusion = FusionConfig::default();
        let grid = VoxelGridConfig::default();
        TruthLayout {
            dims: grid.dims,
            origin_m: grid.origin_m.map(|o| o as f32),
            voxel_m: grid.voxel_m as f32,
            azimuth_deg: fusion.depth_azimuth_deg,
            elevation_deg: fusion.depth_elevation_deg,
        }
    }

    fn room() -> Scene {
        Scene::from_toml_str(
            r#"
            [[box]]
            centre_m = [0.0, 2.75, -0.25]
            size_m = [1.0, 0.5, 1.5]
            material = "metal"
            "#,
        )
        .unwrap()
    }

    #[test]
    fn the_truth_of_a_scene_reads_its_surfaces_and_round_trips() {
        let layout = layout();
        let stamp = FrameStamp { sequence: 42, hw_timestamp_ns: 2_000_000_000, ..FrameStamp::default() };
        let truth = from_scene(&room(), &stamp, &layout).unwrap();
        let h = truth.header;
        assert_eq!((h.depth_dims, h.dims, h.source), ([121, 61], [64, 64, 32], source::SCENE_GEOMETRY));
        assert_eq!(truth.payload.len(), h.payload_len());
        assert_eq!(h.stamp.sequence, 42);
        assert_ne!(h.stamp.flags & FLAG_POSE_VALID, 0);
        // The box's face at 2.5 m straight ahead.
        let depth = h.depth_map(&truth.payload);
        let boresight = depth[30 * 121 + 60];
        assert!((boresight - 2.5).abs() < 1e-3, "boresight depth {boresight}");
        let grid = h.grid();
        let (ix, iy, iz) = grid.voxel_containing([0.0, 2.51, 0.0]).unwrap();
        assert_eq!(h.occupancy(&truth.payload)[grid.index(ix, iy, iz)], 1.0);
        assert!(h.points > 0 && h.occupied_voxels > 0 && h.depth_valid > 0);
        // The message reads back bit for bit (NaN included).
        let bytes = truth.to_bytes();
        let read = Truth::from_bytes(&bytes).unwrap();
        assert_eq!(read.header, truth.header);
        assert!(read.to_bytes() == bytes, "the payload reads back bit for bit");
    }

    #[test]
    fn a_lidar_truth_takes_each_rays_nearest_point_and_voxelises_them() {
        let layout = layout();
        let points = [[0.0, 3.0, 0.0], [0.0, 2.0, 0.0], [0.0, -1.0, 0.0], [2.0, 2.0, 0.0]];
        let truth = from_points(&points, &FrameStamp::default(), &layout).unwrap();
        let h = truth.header;
        assert_eq!(h.source, source::LIDAR);
        // The point behind the sensor lies outside the field of view and is left out.
        assert_eq!(h.points, 3);
        let depth = h.depth_map(&truth.payload);
        assert_eq!(depth[30 * 121 + 60], 2.0, "the nearer of the two boresight points");
        let az45 = depth[30 * 121 + 105];
        assert!((az45 - 8f32.sqrt()).abs() < 1e-5);
        assert_eq!(h.depth_valid, 2);
        assert_eq!(h.occupied_voxels, 3);
    }

    #[test]
    fn a_damaged_message_is_refused_naming_what_is_wrong() {
        let truth = from_points(&[[0.0, 3.0, 0.0]], &FrameStamp::default(), &layout()).unwrap();
        let mut bytes = truth.to_bytes();
        bytes.truncate(bytes.len() - 4);
        let e = Truth::from_bytes(&bytes).unwrap_err().to_string();
        assert!(e.contains("payload values where its header describes"), "{e}");
    }
}
