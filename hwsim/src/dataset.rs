//! Synthetic collections like the seed paper's: indoor environments of varied size, layout and
//! clutter, each with a hand-cart trajectory through it, deterministic from a seed and split by
//! environment (the seed trains on 12 and tests on 8 unseen ones).
//!
//! An environment is a [`Scene`]: an axis-aligned room (walls of plasterboard, concrete, wood or
//! glass; a concrete or wood floor; a plasterboard ceiling), furniture as boxes (tables,
//! cabinets, shelves of wood or metal), spheres and corner reflectors, and a
//! [`Trajectory`] of waypoints every [`WAYPOINT_STEP_S`]:
//! - the cart rolls at `speed_m_s` (the seed's 0.5 m/s) with the sensor 1 m above the floor,
//!   looking where it goes (the sensor's +y is the heading);
//! - it turns smoothly: the yaw rate is redrawn every 2 s (sigma 12 deg/s, at most 30 deg/s)
//!   and eased between draws;
//! - it keeps 0.6 m from walls and furniture, steering toward open space when it gets close.
//!
//! The world frame: x to the right of the start heading, y ahead, z up, the sensor at the origin
//! at time 0 (the board's conventions, `proto/MESSAGES.md`).

use nalgebra::{UnitQuaternion, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::materials::Material;
use crate::motion::{Trajectory, Waypoint};
use crate::scene::{BoxObject, CornerReflector, CornerShape, Room, Scene, Sphere};

/// Waypoints of a generated trajectory are this far apart in time, s.
pub const WAYPOINT_STEP_S: f64 = 0.1;
/// The sensor's height above the floor, m.
pub const SENSOR_HEIGHT_M: f64 = 1.0;
/// The cart keeps at least this much from walls and furniture, m.
pub const CLEARANCE_M: f64 = 0.6;

/// What to generate.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSpec {
    pub seed: u64,
    /// Environments in all; the last `test_environments` of a seeded shuffle are the test split.
    pub environments: usize,
    pub test_environments: usize,
    /// Length of each environment's trajectory, s.
    pub duration_s: f64,
    pub speed_m_s: f64,
}

impl Default for DatasetSpec {
    fn default() -> Self {
        // The seed's split: 12 environments to train on, 8 unseen ones to test on.
        DatasetSpec { seed: 1, environments: 20, test_environments: 8, duration_s: 40.0, speed_m_s: 0.5 }
    }
}

/// Which split an environment belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Train,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

/// One generated environment.
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    pub index: usize,
    pub split: Split,
    /// The room, its furniture and the trajectory.
    pub scene: Scene,
    /// The room's inner extent, m: x, y, z from `min` to `max` (world frame).
    pub room_min_m: [f64; 3],
    pub room_max_m: [f64; 3],
}

impl DatasetSpec {
    /// The split of environment `index`: a shuffle of the indices by the seed, the last
    /// `test_environments` of it test.
    pub fn split_of(&self, index: usize) -> Split {
        let mut order: Vec<usize> = (0..self.environments).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x5eed_5917);
        for i in (1..order.len()).rev() {
            order.swap(i, rng.gen_range(0..=i));
        }
        let test_from = self.environments.saturating_sub(self.test_environments);
        match order.iter().position(|&i| i == index) {
            Some(p) if p >= test_from => Split::Test,
            _ => Split::Train,
        }
    }

    /// Environment `index` (0 to `environments - 1`), the same for the same seed and index.
    pub fn environment(&self, index: usize) -> Environment {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) ^ index as u64);
        let width = rng.gen_range(3.5..8.0);
        let depth = rng.gen_range(4.5..10.0);
        let height = rng.gen_range(2.4..3.2);
        // The cart starts a metre in front of the back wall, in the middle, facing +y.
        let room_min = [-width / 2.0, -1.0, -SENSOR_HEIGHT_M];
        let room_max = [width / 2.0, depth - 1.0, height - SENSOR_HEIGHT_M];
        let wall = |rng: &mut ChaCha8Rng| match rng.gen_range(0..10) {
            0..=5 => Material::Plasterboard,
            6 | 7 => Material::Concrete,
            8 => Material::Wood,
            _ => Material::Glass,
        };
        let room = Room {
            min_m: room_min,
            max_m: room_max,
            material: wall(&mut rng),
            floor_material: Some(if rng.gen_bool(0.7) { Material::Concrete } else { Material::Wood }),
            ceiling_material: Some(Material::Plasterboard),
            left_material: Some(wall(&mut rng)),
            right_material: Some(wall(&mut rng)),
            front_material: Some(wall(&mut rng)),
            back_material: Some(wall(&mut rng)),
            thickness_m: None,
            roughness: None,
        };
        let mut scene = Scene::empty();
        scene.rooms.push(room);
        let footprints = furnish(&mut scene, &mut rng, room_min, room_max);
        scene.trajectory = Some(cart_path(&mut rng, self, room_min, room_max, &footprints));
        Environment { index, split: self.split_of(index), scene, room_min_m: room_min, room_max_m: room_max }
    }
}

/// A piece of furniture's footprint on the floor: centre and half extents (x, y) of its
/// bounding rectangle, m.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Footprint {
    centre: Vector2<f64>,
    half: Vector2<f64>,
}

impl Footprint {
    /// Distance from `p` to the rectangle (0 inside).
    fn distance(&self, p: &Vector2<f64>) -> f64 {
        let d = (p - self.centre).abs() - self.half;
        Vector2::new(d.x.max(0.0), d.y.max(0.0)).norm()
    }

    fn overlaps(&self, other: &Footprint, gap: f64) -> bool {
        let d = (self.centre - other.centre).abs();
        d.x < self.half.x + other.half.x + gap && d.y < self.half.y + other.half.y + gap
    }
}

/// Places furniture in the room; returns the footprints the cart must avoid.
fn furnish(scene: &mut Scene, rng: &mut ChaCha8Rng, min: [f64; 3], max: [f64; 3]) -> Vec<Footprint> {
    let floor = min[2];
    // The start: the cart's first metres stay free, a metre to either side.
    let mut footprints = vec![Footprint { centre: Vector2::new(0.0, 0.4), half: Vector2::new(1.0, 1.4) }];
    let pieces = rng.gen_range(3..=9);
    for _ in 0..pieces {
        // (size x, y, z, material) of a table, a cabinet, a shelf or a low box.
        let (size, material) = match rng.gen_range(0..4) {
            0 => ([rng.gen_range(1.2..1.8), rng.gen_range(0.6..0.9), 0.75], Material::Wood),
            1 => (
                [rng.gen_range(0.5..1.0), rng.gen_range(0.4..0.6), rng.gen_range(1.2..2.0)],
                if rng.gen_bool(0.5) { Material::Metal } else { Material::Wood },
            ),
            2 => ([rng.gen_range(0.8..1.6), 0.35, rng.gen_range(1.5..2.2)], Material::Wood),
            _ => ([rng.gen_range(0.3..0.7), rng.gen_range(0.3..0.7), rng.gen_range(0.3..0.6)], Material::Wood),
        };
        // Axis-aligned or turned by 90 degrees, so that the footprint is exact.
        let turned = rng.gen_bool(0.5);
        let half = if turned { Vector2::new(size[1], size[0]) / 2.0 } else { Vector2::new(size[0], size[1]) / 2.0 };
        for _attempt in 0..20 {
            let centre = Vector2::new(
                rng.gen_range(min[0] + half.x + 0.05..max[0] - half.x - 0.05),
                rng.gen_range(min[1] + half.y + 0.05..max[1] - half.y - 0.05),
            );
            let candidate = Footprint { centre, half };
            if footprints.iter().all(|f| !f.overlaps(&candidate, 0.3)) {
                footprints.push(candidate);
                scene.boxes.push(BoxObject {
                    centre_m: [centre.x, centre.y, floor + size[2] / 2.0],
                    size_m: size,
                    yaw_deg: if turned { 90.0 } else { 0.0 },
                    material,
                    thickness_m: None,
                    roughness: None,
                });
                break;
            }
        }
    }
    // Small objects on the furniture or in the room: spheres (a lamp shade, a bin) and corner
    // reflectors (the seed's calibration targets, and strong point scatterers).
    for _ in 0..rng.gen_range(0..=3) {
        let radius = rng.gen_range(0.08..0.25);
        let at = random_free_point(rng, min, max, &footprints, radius + 0.1);
        if let Some(p) = at {
            scene.spheres.push(Sphere { centre_m: [p.x, p.y, floor + rng.gen_range(radius..1.6)], radius_m: radius });
            footprints.push(Footprint { centre: p, half: Vector2::new(radius, radius) });
        }
    }
    for _ in 0..rng.gen_range(0..=2) {
        if let Some(p) = random_free_point(rng, min, max, &footprints, 0.2) {
            scene.corner_reflectors.push(CornerReflector {
                apex_m: [p.x, p.y, floor + rng.gen_range(0.5..1.5)],
                edge_m: rng.gen_range(0.05..0.15),
                axis: None,
                shape: CornerShape::default(),
            });
            footprints.push(Footprint { centre: p, half: Vector2::new(0.15, 0.15) });
        }
    }
    footprints.remove(0);
    footprints
}

fn random_free_point(
    rng: &mut ChaCha8Rng,
    min: [f64; 3],
    max: [f64; 3],
    footprints: &[Footprint],
    clearance: f64,
) -> Option<Vector2<f64>> {
    (0..20).find_map(|_| {
        let p = Vector2::new(rng.gen_range(min[0] + 0.3..max[0] - 0.3), rng.gen_range(min[1] + 0.3..max[1] - 0.3));
        footprints.iter().all(|f| f.distance(&p) > clearance).then_some(p)
    })
}

/// The cart's path: waypoints every [`WAYPOINT_STEP_S`] at `speed_m_s`, turning smoothly and
/// keeping [`CLEARANCE_M`] from the walls and the furniture.
fn cart_path(
    rng: &mut ChaCha8Rng,
    spec: &DatasetSpec,
    min: [f64; 3],
    max: [f64; 3],
    footprints: &[Footprint],
) -> Trajectory {
    let clearance = |p: &Vector2<f64>| {
        let walls = (p.x - min[0]).min(max[0] - p.x).min(p.y - min[1]).min(max[1] - p.y);
        footprints.iter().map(|f| f.distance(p)).fold(walls, f64::min)
    };
    let steps = (spec.duration_s / WAYPOINT_STEP_S).ceil() as usize;
    let step_m = spec.speed_m_s * WAYPOINT_STEP_S;
    let (mut position, mut heading) = (Vector2::new(0.0, 0.0), 0.0f64);
    let (mut yaw_rate, mut target_rate) = (0.0f64, 0.0f64);
    let max_rate = 30f64.to_radians();
    let mut waypoints = Vec::with_capacity(steps + 1);
    let mut blocked = false;
    for k in 0..=steps {
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading);
        let c = q.coords;
        waypoints.push(Waypoint {
            time_s: k as f64 * WAYPOINT_STEP_S,
            position_m: [position.x, position.y, 0.0],
            orientation_xyzw: [c.x, c.y, c.z, c.w],
        });
        if k % 20 == 0 {
            let draw: f64 = rng.sample(rand_distr::StandardNormal);
            target_rate = (12f64.to_radians() * draw).clamp(-max_rate, max_rate);
        }
        // Ease toward the drawn rate: no step in the yaw rate.
        yaw_rate += (target_rate - yaw_rate) * 0.2;
        // Close to an obstacle: turn toward the heading, among a fan of them, whose next metre
        // keeps the most clearance, as fast as the cart may turn.
        let forward = |h: f64| Vector2::new(-h.sin(), h.cos());
        let path_clearance = |h: f64| {
            [0.05, 0.3, 0.6, 1.0].iter().map(|d| clearance(&(position + forward(h) * *d))).fold(f64::MAX, f64::min)
        };
        if !blocked && path_clearance(heading) < CLEARANCE_M + 0.4 {
            let best = (-6..=6)
                .map(|i| heading + i as f64 * 15f64.to_radians())
                .max_by(|a, b| path_clearance(*a).total_cmp(&path_clearance(*b)))
                .expect("a fan of headings");
            yaw_rate = ((best - heading) / WAYPOINT_STEP_S).clamp(-max_rate * 2.0, max_rate * 2.0);
            target_rate = yaw_rate.clamp(-max_rate, max_rate);
        }
        heading += yaw_rate * WAYPOINT_STEP_S;
        let next = position + forward(heading) * step_m;
        // Never into an obstacle: a cart boxed in stops and turns on the spot (it came from
        // open space, so a way out is behind it at worst).
        blocked = clearance(&next) < CLEARANCE_M;
        if !blocked {
            position = next;
        } else {
            yaw_rate = 2.0 * max_rate;
            target_rate = max_rate;
        }
    }
    Trajectory { waypoints, ..Trajectory::default() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_seed_gives_the_same_environments_and_another_seed_others() {
        let spec = DatasetSpec::default();
        assert_eq!(spec.environment(3), spec.environment(3));
        let other = DatasetSpec { seed: 2, ..spec.clone() };
        assert_ne!(spec.environment(3).scene, other.environment(3).scene);
        assert_ne!(spec.environment(3).scene, spec.environment(4).scene);
    }

    #[test]
    fn an_environment_written_as_a_scene_file_reads_back_the_same() {
        let environment = DatasetSpec::default().environment(5);
        let text = toml::to_string(&environment.scene).unwrap();
        let read = Scene::from_toml_str(&text).unwrap();
        assert_eq!(read.rooms, environment.scene.rooms);
        assert_eq!(read.boxes, environment.scene.boxes);
        assert_eq!(read.trajectory, environment.scene.trajectory);
    }

    #[test]
    fn the_split_is_by_environment_twelve_and_eight() {
        let spec = DatasetSpec::default();
        let test: Vec<usize> = (0..20).filter(|&i| spec.split_of(i) == Split::Test).collect();
        assert_eq!(test.len(), 8);
        assert_eq!(test, (0..20).filter(|&i| spec.environment(i).split == Split::Test).collect::<Vec<_>>());
        // Another seed draws other test environments.
        let other = DatasetSpec { seed: 7, ..spec.clone() };
        assert_ne!(test, (0..20).filter(|&i| other.split_of(i) == Split::Test).collect::<Vec<_>>());
    }

    #[test]
    fn environments_vary_in_size_and_clutter_and_are_valid_scenes() {
        let spec = DatasetSpec::default();
        let (mut widths, mut pieces, mut glass) = (Vec::new(), Vec::new(), 0);
        for i in 0..spec.environments {
            let env = spec.environment(i);
            env.scene.validate().unwrap_or_else(|e| panic!("environment {i}: {e}"));
            widths.push(env.room_max_m[0] - env.room_min_m[0]);
            pieces.push(env.scene.boxes.len());
            let room = &env.scene.rooms[0];
            let walls = [room.left_material, room.right_material, room.front_material, room.back_material];
            glass += walls.contains(&Some(Material::Glass)) as usize;
        }
        let spread = widths.iter().cloned().fold(0.0, f64::max) - widths.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 2.0, "room widths {widths:?}");
        assert!(pieces.iter().min() < pieces.iter().max(), "furniture {pieces:?}");
        assert!(glass >= 2, "{glass} of 20 rooms with a glass wall");
    }

    #[test]
    fn the_cart_rolls_at_half_a_metre_a_second_turns_smoothly_and_keeps_clear() {
        let spec = DatasetSpec::default();
        let mut speeds = Vec::new();
        for i in 0..spec.environments {
            let env = spec.environment(i);
            let trajectory = env.scene.trajectory.as_ref().unwrap();
            let footprints: Vec<Footprint> = env
                .scene
                .boxes
                .iter()
                .map(|b| {
                    let (x, y) =
                        if b.yaw_deg == 90.0 { (b.size_m[1], b.size_m[0]) } else { (b.size_m[0], b.size_m[1]) };
                    Footprint { centre: Vector2::new(b.centre_m[0], b.centre_m[1]), half: Vector2::new(x, y) / 2.0 }
                })
                .collect();
            let (mut moved, mut turned_deg, mut worst_rate) = (0.0, 0.0f64, 0.0f64);
            for pair in trajectory.waypoints.windows(2) {
                let (a, b) = (&pair[0], &pair[1]);
                let step = Vector3::from(b.position_m) - Vector3::from(a.position_m);
                moved += step.norm();
                assert!(step.norm() <= 0.5 * WAYPOINT_STEP_S + 1e-9);
                let qa = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(a.orientation_xyzw));
                let qb = UnitQuaternion::from_quaternion(nalgebra::Quaternion::from(b.orientation_xyzw));
                let rate = qa.angle_to(&qb).to_degrees() / WAYPOINT_STEP_S;
                worst_rate = worst_rate.max(rate);
                turned_deg += qa.angle_to(&qb).to_degrees();
                let p = Vector2::new(b.position_m[0], b.position_m[1]);
                let walls = (p.x - env.room_min_m[0])
                    .min(env.room_max_m[0] - p.x)
                    .min(p.y - env.room_min_m[1])
                    .min(env.room_max_m[1] - p.y);
                assert!(walls >= CLEARANCE_M - 1e-9, "environment {i}: {walls:.2} m from a wall at {p}");
                for f in &footprints {
                    assert!(f.distance(&p) >= CLEARANCE_M - 1e-9, "environment {i}: into furniture at {p}");
                }
            }
            // A boxed-in cart stops to turn on the spot: slower on average, never faster.
            let speed = moved / spec.duration_s;
            assert!((0.3..=0.5 + 1e-9).contains(&speed), "environment {i}: {speed:.3} m/s on average");
            speeds.push(speed);
            assert!(turned_deg > 30.0, "environment {i}: the cart turned only {turned_deg:.0} deg");
            assert!(worst_rate <= 61.0, "environment {i}: {worst_rate:.0} deg/s at once");
        }
        let mean = speeds.iter().sum::<f64>() / speeds.len() as f64;
        assert!(mean >= 0.42, "{mean:.3} m/s over the environments: {speeds:?}");
    }
}
