//! Ground truth for simulated recordings: the sensor pose of a frame and a LiDAR-like depth map
//! over the sensor's field of view, ray cast into the scene geometry.
//!
//! The depth map has one ray per (azimuth, elevation) cell, direction
//! `[cos(el) sin(az), cos(el) cos(az), sin(el)]` in the sensor frame (as `rascene_proto::geometry`),
//! cast from the sensor's position; each value is the Euclidean distance (m) to the first surface
//! hit, `f32::INFINITY` where the ray leaves the scene. What a ray hits: planes, box faces, room
//! surfaces, spheres and corner-reflector plates. Not hit: `[[point]]` scatterers (they have no
//! extent) and `[[layer]]` sheets mounted on the device (they are not part of the scene a LiDAR
//! beside the radar would see, and are what the radar sees through).

use nalgebra::Vector3;

use rascene_proto::voxel_grid::VoxelGridHeader;

use crate::materials::Material;
use crate::motion::Pose;
use crate::scene::{CornerShape, PointLike, Scene, Surface, SurfaceFrame, SurfaceOptics};

/// The angular grid of a depth map, degrees. The default is the seed paper's field of view,
/// +-60 deg azimuth and +-30 deg elevation, at 1 deg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldOfView {
    pub azimuth_deg: [f64; 2],
    pub elevation_deg: [f64; 2],
    pub resolution_deg: f64,
}

impl Default for FieldOfView {
    fn default() -> Self {
        FieldOfView { azimuth_deg: [-60.0, 60.0], elevation_deg: [-30.0, 30.0], resolution_deg: 1.0 }
    }
}

impl FieldOfView {
    /// Cells along azimuth: both ends included.
    pub fn azimuth_cells(&self) -> usize {
        cells(self.azimuth_deg, self.resolution_deg)
    }

    pub fn elevation_cells(&self) -> usize {
        cells(self.elevation_deg, self.resolution_deg)
    }

    pub fn azimuth_of(&self, column: usize) -> f64 {
        self.azimuth_deg[0] + column as f64 * self.resolution_deg
    }

    pub fn elevation_of(&self, row: usize) -> f64 {
        self.elevation_deg[0] + row as f64 * self.resolution_deg
    }
}

fn cells(range: [f64; 2], resolution: f64) -> usize {
    ((range[1] - range[0]) / resolution + 1e-9).floor() as usize + 1
}

/// Unit ray of azimuth `az_deg` (toward +x) and elevation `el_deg` (toward +z), sensor frame.
pub fn ray_direction(az_deg: f64, el_deg: f64) -> Vector3<f64> {
    let (az, el) = (az_deg.to_radians(), el_deg.to_radians());
    Vector3::new(el.cos() * az.sin(), el.cos() * az.cos(), el.sin())
}

/// Range to the first hit of every ray of a field of view.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub fov: FieldOfView,
    /// `depth_m[row * azimuth_cells + column]`, rows ascending in elevation, columns ascending in
    /// azimuth.
    pub depth_m: Vec<f32>,
}

impl DepthMap {
    pub fn at(&self, column: usize, row: usize) -> f32 {
        self.depth_m[row * self.fov.azimuth_cells() + column]
    }
}

/// The ground truth of one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    pub frame_counter: u64,
    pub hw_timestamp_ns: u64,
    /// Sensor position in the world frame, m.
    pub position_m: [f64; 3],
    /// Sensor orientation (sensor -> world rotation) as [x, y, z, w].
    pub orientation_xyzw: [f64; 4],
    pub depth: DepthMap,
}

/// The ground truth of the frame at `hw_timestamp_ns` (board time) of `scene`.
pub fn ground_truth(scene: &Scene, frame_counter: u64, hw_timestamp_ns: u64, fov: &FieldOfView) -> GroundTruth {
    let pose = scene.at_time(hw_timestamp_ns as f64 * 1e-9).sensor_pose();
    GroundTruth {
        frame_counter,
        hw_timestamp_ns,
        position_m: pose.position_m.into(),
        orientation_xyzw: pose.orientation_xyzw(),
        depth: depth_map(scene, &pose, fov),
    }
}

/// The depth map of `scene` seen from `pose` over `fov`.
pub fn depth_map(scene: &Scene, pose: &Pose, fov: &FieldOfView) -> DepthMap {
    let surfaces: Vec<_> = scene.surfaces().into_iter().filter(|s| s.frame == SurfaceFrame::World).collect();
    let objects = scene.point_likes();
    let (columns, rows) = (fov.azimuth_cells(), fov.elevation_cells());
    let mut depth_m = Vec::with_capacity(columns * rows);
    for row in 0..rows {
        for column in 0..columns {
            let dir = pose.sensor_direction_to_world(&ray_direction(fov.azimuth_of(column), fov.elevation_of(row)));
            let origin = pose.position_m;
            let nearest = cast(&surfaces, &objects, &origin, &dir, None).unwrap_or(f64::INFINITY);
            depth_m.push(nearest as f32);
        }
    }
    DepthMap { fov: *fov, depth_m }
}

/// First hit (t > 0 along the unit `dir`) of a sphere or a corner reflector's plates.
fn object_hit(object: &PointLike, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<f64> {
    match *object {
        PointLike::Isotropic { .. } => None,
        PointLike::Sphere { centre, radius_m } => {
            let oc = origin - centre;
            let b = oc.dot(dir);
            let discriminant = b * b - (oc.norm_squared() - radius_m * radius_m);
            if discriminant < 0.0 {
                return None;
            }
            let root = discriminant.sqrt();
            [-b - root, -b + root].into_iter().find(|&t| t > 0.0)
        }
        PointLike::Corner { apex, axis, edge_m, shape } => {
            let edges = PointLike::corner_edges(&axis);
            // Plate k spans the two edges other than edge k.
            (0..3)
                .filter_map(|k| {
                    let (e1, e2, n) = (edges[(k + 1) % 3], edges[(k + 2) % 3], edges[k]);
                    let denominator = dir.dot(&n);
                    if denominator.abs() < 1e-15 {
                        return None;
                    }
                    let t = (apex - origin).dot(&n) / denominator;
                    let p = origin + dir * t - apex;
                    let (a, b) = (p.dot(&e1) / edge_m, p.dot(&e2) / edge_m);
                    let inside = a >= 0.0
                        && b >= 0.0
                        && match shape {
                            CornerShape::Square => a <= 1.0 && b <= 1.0,
                            CornerShape::Triangular => a + b <= 1.0,
                        };
                    (t > 0.0 && inside).then_some(t)
                })
                .fold(None, |best: Option<f64>, t| Some(best.map_or(t, |b| b.min(t))))
        }
    }
}

/// What a ray does at a surface, for the sensor whose ground truth is cast.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encounter {
    /// The surface returns the ray: a range.
    Return,
    /// The ray goes on through it (glass, for a near-infrared LiDAR).
    PassThrough,
    /// The ray is lost: reflected away specularly (polished metal off its normal).
    Lost,
}

/// How a surface appears to a ray at incidence cosine `cos_incidence`: to the scene's geometry
/// every surface returns; to a LiDAR glass is transparent and metal a mirror that returns only
/// near its normal.
fn encounter(surface: &Surface, cos_incidence: f64, lidar: Option<&LidarModel>) -> Encounter {
    let Some(lidar) = lidar else { return Encounter::Return };
    match surface.optics {
        SurfaceOptics::Slab { material: Material::Glass, .. } => Encounter::PassThrough,
        SurfaceOptics::Slab { material: Material::Metal, .. }
            if cos_incidence < lidar.metal_max_incidence_deg.to_radians().cos() =>
        {
            Encounter::Lost
        }
        _ => Encounter::Return,
    }
}

/// Range along the unit `dir` from `origin` to the first surface that returns the ray, `None`
/// when it leaves the scene or is lost.
fn cast(
    surfaces: &[Surface],
    objects: &[PointLike],
    origin: &Vector3<f64>,
    dir: &Vector3<f64>,
    lidar: Option<&LidarModel>,
) -> Option<f64> {
    // What the ray passes through does not stop it: the nearest of the rest decides.
    surfaces
        .iter()
        .filter_map(|s| s.ray_hit(origin, dir).map(|t| (t, encounter(s, dir.dot(&s.normal).abs(), lidar))))
        .chain(objects.iter().filter_map(|o| object_hit(o, origin, dir).map(|t| (t, Encounter::Return))))
        .filter(|&(_, e)| e != Encounter::PassThrough)
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .and_then(|(t, e)| (e == Encounter::Return).then_some(t))
}

/// A LiDAR like the seed's ground-truth sensor, an Ouster OS0-128: `channels` beams spread
/// evenly over `vertical_fov_deg`, `columns` per revolution, returns between `min_range_m` and
/// `max_range_m`. At its 865 nm glass is transparent (it ranges what lies behind) and polished
/// metal a mirror (a return only within `metal_max_incidence_deg` of the normal).
#[derive(Debug, Clone, PartialEq)]
pub struct LidarModel {
    pub channels: usize,
    pub vertical_fov_deg: [f64; 2],
    pub columns: usize,
    pub min_range_m: f64,
    pub max_range_m: f64,
    pub metal_max_incidence_deg: f64,
}

impl LidarModel {
    /// The OS0-128's data sheet: 128 channels over 90 deg (+-45), 1024 columns, 0.3 to 50 m.
    pub fn os0_128() -> LidarModel {
        LidarModel {
            channels: 128,
            vertical_fov_deg: [-45.0, 45.0],
            columns: 1024,
            min_range_m: 0.3,
            max_range_m: 50.0,
            metal_max_incidence_deg: 15.0,
        }
    }

    /// Elevation of beam `channel` (0 the lowest), deg.
    pub fn elevation_deg(&self, channel: usize) -> f64 {
        let [low, high] = self.vertical_fov_deg;
        low + (high - low) * channel as f64 / (self.channels - 1).max(1) as f64
    }

    /// Azimuth of column `column`, deg, in -180..180 (0 along the LiDAR's +y).
    pub fn azimuth_deg(&self, column: usize) -> f64 {
        -180.0 + 360.0 * column as f64 / self.columns as f64
    }
}

/// One LiDAR scan from `pose` (the LiDAR's own, +y its column 0 direction, z up), cropped to
/// `crop`: the returns as points in the LiDAR's frame, m. Beams with no return (out of range,
/// lost on metal, nothing behind the glass) give no point, as the sensor gives none.
pub fn lidar_scan(scene: &Scene, pose: &Pose, model: &LidarModel, crop: &FieldOfView) -> Vec<[f32; 3]> {
    let surfaces: Vec<_> = scene.surfaces().into_iter().filter(|s| s.frame == SurfaceFrame::World).collect();
    let objects = scene.point_likes();
    let mut points = Vec::new();
    for channel in 0..model.channels {
        let elevation = model.elevation_deg(channel);
        if elevation < crop.elevation_deg[0] || elevation > crop.elevation_deg[1] {
            continue;
        }
        for column in 0..model.columns {
            let azimuth = model.azimuth_deg(column);
            if azimuth < crop.azimuth_deg[0] || azimuth > crop.azimuth_deg[1] {
                continue;
            }
            let local = ray_direction(azimuth, elevation);
            let dir = pose.sensor_direction_to_world(&local);
            let range = cast(&surfaces, &objects, &pose.position_m, &dir, Some(model));
            if let Some(r) = range.filter(|r| (model.min_range_m..=model.max_range_m).contains(r)) {
                let p = local * r;
                points.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
    }
    points
}

/// 1 for every voxel of `grid` (the layout of `<prefix>/voxel_grid`, sensor frame) holding one
/// of `points`, else 0, in the grid's index order.
pub fn voxelise(grid: &VoxelGridHeader, points: impl IntoIterator<Item = [f64; 3]>) -> Vec<u8> {
    let mut occupied = vec![0u8; grid.dims.iter().map(|&n| n as usize).product()];
    for p in points {
        if let Some((ix, iy, iz)) = grid.voxel_containing(p.map(|c| c as f32)) {
            occupied[grid.index(ix, iy, iz)] = 1;
        }
    }
    occupied
}

/// The surfaces the sensor at `pose` sees over `fov`, as occupancy of `grid`: the first hits of
/// rays every `resolution_deg` (fine enough that neighbouring hits lie closer than a voxel)
/// voxelised in the sensor frame. This is the seed's ground truth, a LiDAR's visible surfaces,
/// with the scene's exact geometry in place of a LiDAR.
pub fn visible_occupancy(scene: &Scene, pose: &Pose, fov: &FieldOfView, grid: &VoxelGridHeader) -> Vec<u8> {
    let fine = FieldOfView { resolution_deg: fov.resolution_deg.min(0.25), ..*fov };
    let map = depth_map(scene, pose, &fine);
    let points = (0..fine.elevation_cells()).flat_map(|row| {
        let map = &map;
        (0..fine.azimuth_cells()).filter_map(move |column| {
            let range = map.at(column, row) as f64;
            range.is_finite().then(|| {
                let p = ray_direction(fine.azimuth_of(column), fine.elevation_of(row)) * range;
                [p.x, p.y, p.z]
            })
        })
    });
    voxelise(grid, points)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::{BoxObject, Room};

    /// A plasterboard room with a metal front wall 4 m ahead and a glass right wall, and a metal
    /// cabinet face-on 2.5 m ahead on the boresight.
    fn room() -> Scene {
        let mut scene = Scene::empty();
        scene.rooms.push(Room {
            min_m: [-2.0, -1.0, -1.0],
            max_m: [2.0, 4.0, 1.5],
            material: Material::Plasterboard,
            floor_material: None,
            ceiling_material: None,
            left_material: None,
            right_material: Some(Material::Glass),
            front_material: Some(Material::Metal),
            back_material: None,
            thickness_m: None,
            roughness: None,
        });
        scene.boxes.push(BoxObject {
            centre_m: [0.0, 2.75, 0.0],
            size_m: [0.6, 0.5, 1.0],
            yaw_deg: 0.0,
            material: Material::Metal,
            thickness_m: None,
            roughness: None,
        });
        scene
    }

    #[test]
    fn the_visible_surfaces_occupy_their_voxels_and_what_hides_behind_them_does_not() {
        let grid =
            VoxelGridHeader { dims: [64, 64, 32], voxel_m: 0.12, origin_m: [-3.84, 0.0, -1.92], ..Default::default() };
        let occupied = visible_occupancy(&room(), &Pose::identity(), &FieldOfView::default(), &grid);
        let at = |p: [f32; 3]| {
            let (ix, iy, iz) = grid.voxel_containing(p).unwrap();
            occupied[grid.index(ix, iy, iz)]
        };
        // The cabinet's face at y = 2.5 m on the boresight (voxel 2.40..2.52 m).
        assert_eq!(at([0.0, 2.46, 0.0]), 1);
        // Behind it, the front wall is hidden on the boresight; beside it, seen.
        assert_eq!(at([0.0, 3.98, 0.0]), 0);
        assert_eq!(at([-1.5, 3.98, 0.0]), 1);
        // Free space between.
        assert_eq!(at([0.0, 1.5, 0.0]), 0);
        // Surfaces, not volumes: a few thousand voxels of the 131072.
        let count = occupied.iter().filter(|&&o| o == 1).count();
        assert!((1000..20_000).contains(&count), "{count} voxels");
    }

    #[test]
    fn a_lidar_sees_through_glass_loses_metal_off_its_normal_and_ranges_the_rest() {
        let scene = room();
        let model = LidarModel::os0_128();
        let crop = FieldOfView::default();
        let points = lidar_scan(&scene, &Pose::identity(), &model, &crop);
        // Beams over +-30 deg of elevation: 84 of the 128, 90 / 127 = 0.709 deg apart.
        let rows = (0..model.channels).filter(|&c| model.elevation_deg(c).abs() <= 30.0).count();
        assert_eq!(rows, 84);
        let near = |x: f32, y: f32, z: f32, d: f32| {
            points.iter().any(|p| ((p[0] - x).powi(2) + (p[1] - y).powi(2) + (p[2] - z).powi(2)).sqrt() < d)
        };
        // The cabinet face-on on the boresight: ranged at 2.5 m.
        assert!(near(0.0, 2.5, 0.0, 0.05));
        // Through the glass wall at x = 2 (seen from 39 deg of azimuth on, at the height of the
        // sensor) the beams find nothing beyond it: no return there at all.
        let through_glass = points
            .iter()
            .filter(|p| {
                p[0].atan2(p[1]).to_degrees() > 40.0 && (p[2] / p[1].hypot(p[0])).atan().to_degrees().abs() < 10.0
            })
            .count();
        assert_eq!(through_glass, 0);
        // The plasterboard wall at x = -2 is ranged.
        assert!(points.iter().any(|p| (p[0] + 2.0).abs() < 0.02));
        // The metal front wall returns only within 15 deg of its normal; off it, it is lost.
        let on_front: Vec<f32> = points
            .iter()
            .filter(|p| (p[1] - 4.0).abs() < 0.01 && p[0].abs() < 1.95 && p[2] > -0.95 && p[2] < 1.45)
            .map(|p| (p[1] / (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt()).acos().to_degrees())
            .collect();
        assert!(!on_front.is_empty(), "the metal wall face-on is ranged");
        assert!(on_front.iter().all(|&off_normal| off_normal <= 15.01), "{on_front:?}");
        assert!(points.iter().filter(|p| p[1] > 3.9).count() < 2000);
        // The scene's own geometry (no LiDAR) sees the glass wall.
        let map = depth_map(&scene, &Pose::identity(), &crop);
        let column = crop.azimuth_cells() - 1;
        let row = crop.elevation_cells() / 2;
        assert!((map.at(column, row) - 2.0 / 60f32.to_radians().sin()).abs() < 0.01);
    }
}
