//! Scenes: what the simulated radar looks at, read from TOML.
//!
//! World frame: the scene's objects. Without a `[trajectory]` the sensor sits at the world origin
//! with identity orientation, so world = sensor frame (as in `rascene_proto::geometry`: x right,
//! y boresight, z up). `[[layer]]` sheets are the exception: they are mounted on the sensor and
//! given in the sensor frame. Every kind, with its keys, is documented in `hwsim/README.md`:
//!
//! ```toml
//! [[point]]                          # isotropic point scatterer
//! position_m = [1.0, 3.0, 0.2]
//! rcs_dbsm = 0.0
//!
//! [[plane]]
//! point_m = [0.0, 6.0, 0.0]          # any point of the plane (the centre of a finite one)
//! normal = [0.0, -1.0, 0.0]          # need not be unit length
//! material = "concrete"              # or reflection_loss_db = 8.0 (explicit, angle-independent)
//! thickness_m = 0.2                  # optional (the material's default thickness)
//! roughness = 0.2                    # optional diffuse-clutter roughness S
//! half_extent_m = [3.0, 1.5]         # optional: a finite rectangle, see below
//!
//! [[sphere]]
//! centre_m = [0.0, 2.0, 0.0]
//! radius_m = 0.05
//!
//! [[corner_reflector]]
//! apex_m = [0.0, 2.5, 0.0]
//! edge_m = 0.05
//! axis = [0.0, -1.0, 0.0]            # optional: boresight of the reflector, default toward the origin
//!
//! [[box]]
//! centre_m = [1.0, 3.0, -1.1]
//! size_m = [1.2, 0.6, 0.8]
//! yaw_deg = 20.0
//! material = "wood"
//!
//! [[room]]
//! min_m = [-3.0, -1.0, -1.5]
//! max_m = [3.0, 6.0, 1.5]
//! material = "plasterboard"
//! floor_material = "concrete"
//!
//! [[layer]]                          # a sheet in front of the device, sensor frame
//! distance_m = 0.3
//! material = "paper"
//!
//! [clutter]
//! spacing_m = 0.1
//! ```
//!
//! Finite planes: `half_extent_m = [a, b]` bounds the plane to a rectangle centred on `point_m`,
//! `a` along the in-plane axis `u = normalize(z x n)` (horizontal) and `b` along `v = n x u`.
//! For a plane whose normal is vertical (floor, ceiling) `z x n` vanishes and `u = x`.
//! So for a wall facing the sensor (`n = -y`) `a` is its half-width along x and `b` its
//! half-height along z; for a floor (`n = +z`) `a` runs along x and `b` along y.

use std::path::{Path, PathBuf};

use nalgebra::{Rotation3, Unit, Vector3};
use rascene_proto::error::check_range;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::materials::Material;
use crate::motion::{Pose, Trajectory};
use crate::world::{check_position, MAX_SCENE_DISTANCE_M};

/// Accepted radar cross sections, dBsm.
pub const RCS_DBSM_RANGE: (f64, f64) = (-80.0, 40.0);
/// Accepted reflection losses (|Gamma|^2 as a positive loss), dB.
pub const REFLECTION_LOSS_DB_RANGE: (f64, f64) = (0.0, 60.0);
/// Accepted slab thicknesses, m.
pub const THICKNESS_M_RANGE: (f64, f64) = (1e-5, 2.0);
/// Accepted diffuse-clutter roughness S (0 switches a surface's clutter off).
pub const ROUGHNESS_RANGE: (f64, f64) = (0.0, 1.0);
/// Accepted clutter sample spacings, m.
pub const CLUTTER_SPACING_M_RANGE: (f64, f64) = (0.02, 1.0);
/// Roughness of a surface with a material when the scene gives none.
pub const DEFAULT_ROUGHNESS: f64 = 0.2;
/// The most diffuse-clutter scatterers a scene may need (`scenes/office.toml` needs 17 838;
/// each costs memory and time for every Tx/Rx pair of every frame).
pub const MAX_CLUTTER_SCATTERERS: u64 = 250_000;
/// Spacing of the diffuse-clutter scatterers when the scene gives none, m.
pub const DEFAULT_CLUTTER_SPACING_M: f64 = 0.1;

/// The default scene of `rascened --sim`; also `hwsim/scenes/default_room.toml`.
const DEFAULT_ROOM_TOML: &str = include_str!("../scenes/default_room.toml");

#[derive(Debug, Error)]
pub enum SceneError {
    #[error("scene is not valid TOML or has an unknown key: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("scene value rejected: {0}")]
    Invalid(#[from] ConfigError),
    #[error("cannot read scene file {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("scene file {path}: {source}")]
    InFile { path: PathBuf, source: Box<SceneError> },
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    #[serde(rename = "point", default)]
    pub points: Vec<PointTarget>,
    #[serde(rename = "plane", default)]
    pub planes: Vec<Plane>,
    #[serde(rename = "sphere", default, skip_serializing_if = "Vec::is_empty")]
    pub spheres: Vec<Sphere>,
    #[serde(rename = "corner_reflector", default, skip_serializing_if = "Vec::is_empty")]
    pub corner_reflectors: Vec<CornerReflector>,
    #[serde(rename = "box", default, skip_serializing_if = "Vec::is_empty")]
    pub boxes: Vec<BoxObject>,
    #[serde(rename = "room", default, skip_serializing_if = "Vec::is_empty")]
    pub rooms: Vec<Room>,
    #[serde(rename = "layer", default, skip_serializing_if = "Vec::is_empty")]
    pub layers: Vec<Layer>,
    #[serde(default)]
    pub clutter: ClutterParams,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<Trajectory>,
    /// Board time (s) at which the scene is seen: the sensor pose is the trajectory's pose at this
    /// time. The board sets it to each frame's timestamp (see [`Scene::at_time`]).
    #[serde(skip)]
    pub sensor_time_s: f64,
}

/// An isotropic point scatterer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointTarget {
    pub position_m: [f64; 3],
    pub rcs_dbsm: f64,
}

/// A flat specular reflector (wall, floor, metal plate), infinite unless `half_extent_m` is given.
/// Its surface is either `material` (+ optional `thickness_m`: angle-dependent slab physics) or
/// an explicit `reflection_loss_db` (|Gamma| fixed, opaque, no clutter unless `roughness` is set).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plane {
    pub point_m: [f64; 3],
    pub normal: [f64; 3],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reflection_loss_db: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub material: Option<Material>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughness: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_extent_m: Option<[f64; 2]>,
}

/// A perfectly conducting sphere: RCS pi r^2 at every aspect (optical region, r >> lambda).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sphere {
    pub centre_m: [f64; 3],
    pub radius_m: f64,
}

/// The plate shape of a trihedral corner reflector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CornerShape {
    /// Three square plates of edge a: peak RCS 12 pi a^4 / lambda^2.
    #[default]
    Square,
    /// Three triangular plates with legs a: peak RCS 4 pi a^4 / (3 lambda^2).
    Triangular,
}

/// A metal trihedral corner reflector with its apex at `apex_m`, opening toward `axis`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CornerReflector {
    pub apex_m: [f64; 3],
    pub edge_m: f64,
    /// Boresight of the reflector (its symmetry axis, pointing out of the corner); default toward
    /// the world origin.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis: Option<[f64; 3]>,
    #[serde(default)]
    pub shape: CornerShape,
}

/// A box of six finite planar faces (outward normals), turned by `yaw_deg` about the vertical.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxObject {
    pub centre_m: [f64; 3],
    pub size_m: [f64; 3],
    #[serde(default)]
    pub yaw_deg: f64,
    pub material: Material,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughness: Option<f64>,
}

/// An axis-aligned room: six inward-facing planes between the corners `min_m` and `max_m`.
/// `material` applies to every surface without its own `*_material`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
    pub material: Material,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub floor_material: Option<Material>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ceiling_material: Option<Material>,
    /// The wall at x = min (left of a sensor looking along +y).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left_material: Option<Material>,
    /// The wall at x = max.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right_material: Option<Material>,
    /// The wall at y = max (ahead).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub front_material: Option<Material>,
    /// The wall at y = min (behind).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub back_material: Option<Material>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roughness: Option<f64>,
}

/// A thin sheet mounted on the device, perpendicular to boresight at `distance_m` ahead of the
/// array (sensor frame): every path through it crosses it twice.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Layer {
    pub distance_m: f64,
    pub material: Material,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub thickness_m: Option<f64>,
    /// Optional finite sheet: half-width along x, half-height along z (sensor frame).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub half_extent_m: Option<[f64; 2]>,
}

/// Diffuse clutter: random-phase point scatterers on every finite surface with a roughness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClutterParams {
    /// Grid spacing of the scatterers on each surface (one per cell, jittered), m.
    pub spacing_m: f64,
    /// Switches the diffuse clutter of the whole scene on or off.
    pub enabled: bool,
}

impl Default for ClutterParams {
    fn default() -> Self {
        ClutterParams { spacing_m: DEFAULT_CLUTTER_SPACING_M, enabled: true }
    }
}

/// How a surface reflects and transmits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SurfaceOptics {
    /// `reflection_loss_db`: Gamma = -|Gamma| at every angle; opaque.
    FixedReflection { magnitude: f64 },
    /// A slab of a material: P.2040 slab physics (see [`crate::materials`]).
    Slab { material: Material, thickness_m: f64 },
}

/// Which frame a surface is given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SurfaceFrame {
    World,
    /// Mounted on the sensor (`[[layer]]`).
    Sensor,
}

/// A planar surface of the scene with its unit normal and in-plane axes, infinite unless
/// `half_extent_m` bounds it to a rectangle `|(p - origin) . u| <= a`, `|(p - origin) . v| <= b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Surface {
    pub origin: Vector3<f64>,
    pub normal: Vector3<f64>,
    pub axis_u: Vector3<f64>,
    pub axis_v: Vector3<f64>,
    pub half_extent_m: Option<[f64; 2]>,
    pub optics: SurfaceOptics,
    /// Diffuse-clutter roughness S (0: none).
    pub roughness: f64,
    pub frame: SurfaceFrame,
}

impl Surface {
    /// The diffuse-clutter scatterers of this surface at `spacing_m`: cells along u and v, each
    /// no larger than the spacing; `None` for a surface without clutter (unbounded, smooth, or
    /// carried with the sensor).
    pub fn clutter_grid(&self, spacing_m: f64) -> Option<(usize, usize)> {
        let [a, b] = self.half_extent_m?;
        if self.roughness <= 0.0 || self.frame != SurfaceFrame::World {
            return None;
        }
        Some(((2.0 * a / spacing_m).ceil() as usize, (2.0 * b / spacing_m).ceil() as usize))
    }

    /// The unit normal and in-plane axes of a `[[plane]]`:  `u = normalize(z x n)` (`x` for a horizontal plane), `v = n x u`.
    pub fn default_axes(normal: Vector3<f64>) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        let normal = normal.normalize();
        let horizontal = Vector3::z().cross(&normal);
        // A floor or ceiling has no horizontal axis defined by z x n; x lies in it.
        let axis_u = if horizontal.norm() > 1e-9 { horizontal.normalize() } else { Vector3::x() };
        (normal, axis_u, normal.cross(&axis_u))
    }

    /// Whether the point of the plane `p` lies inside the rectangle (always for infinite planes).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        match self.half_extent_m {
            None => true,
            Some([a, b]) => {
                let d = p - self.origin;
                d.dot(&self.axis_u).abs() <= a && d.dot(&self.axis_v).abs() <= b
            }
        }
    }

    /// Signed distance of `p` from the plane along the normal.
    pub fn height(&self, p: &Vector3<f64>) -> f64 {
        (p - self.origin).dot(&self.normal)
    }

    /// Parameter t > 0 of the first crossing of the ray `origin + t dir` with the surface.
    pub fn ray_hit(&self, origin: &Vector3<f64>, dir: &Vector3<f64>) -> Option<f64> {
        let denominator = dir.dot(&self.normal);
        if denominator.abs() < 1e-15 {
            return None;
        }
        let t = -self.height(origin) / denominator;
        (t > 0.0 && self.contains(&(origin + dir * t))).then_some(t)
    }

    /// The same surface moved by the rigid transform `p -> rotation * p + translation`.
    pub fn transformed(&self, rotation: &Rotation3<f64>, translation: &Vector3<f64>) -> Surface {
        Surface {
            origin: rotation * self.origin + translation,
            normal: rotation * self.normal,
            axis_u: rotation * self.axis_u,
            axis_v: rotation * self.axis_v,
            ..self.clone()
        }
    }
}

/// A point-like scatterer of the scene, world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PointLike {
    Isotropic { position: Vector3<f64>, rcs_m2: f64 },
    Sphere { centre: Vector3<f64>, radius_m: f64 },
    Corner { apex: Vector3<f64>, axis: Unit<Vector3<f64>>, edge_m: f64, shape: CornerShape },
}

/// Half-width (off-axis angle) at which a trihedral's RCS is 3 dB below its peak, deg.
pub const CORNER_HALF_POWER_ANGLE_DEG: f64 = 20.0;
/// Off-axis angle beyond which a trihedral returns nothing: arccos(1/sqrt 3) = 54.7 deg, where
/// one plate is seen edge-on and the triple-bounce aperture closes.
pub const CORNER_CUTOFF_ANGLE_DEG: f64 = 54.735_610_317_245_35;

impl CornerShape {
    /// Peak (on-axis) RCS of a trihedral of edge `edge_m` at `wavelength_m`, m^2.
    pub fn peak_rcs_m2(self, edge_m: f64, wavelength_m: f64) -> f64 {
        let a4 = edge_m.powi(4);
        match self {
            CornerShape::Square => 12.0 * std::f64::consts::PI * a4 / (wavelength_m * wavelength_m),
            CornerShape::Triangular => 4.0 * std::f64::consts::PI * a4 / (3.0 * wavelength_m * wavelength_m),
        }
    }
}

impl PointLike {
    /// RCS toward the direction `toward` (from the scatterer, any length), m^2. Corner
    /// reflectors fall off as a Gaussian in the off-axis angle psi with 3 dB at
    /// [`CORNER_HALF_POWER_ANGLE_DEG`] and vanish beyond [`CORNER_CUTOFF_ANGLE_DEG`].
    pub fn rcs_m2(&self, toward: &Vector3<f64>, wavelength_m: f64) -> f64 {
        match *self {
            PointLike::Isotropic { rcs_m2, .. } => rcs_m2,
            PointLike::Sphere { radius_m, .. } => std::f64::consts::PI * radius_m * radius_m,
            PointLike::Corner { axis, edge_m, shape, .. } => {
                let cos_psi = (toward.normalize().dot(&axis)).clamp(-1.0, 1.0);
                let psi_deg = cos_psi.acos().to_degrees();
                if psi_deg >= CORNER_CUTOFF_ANGLE_DEG {
                    return 0.0;
                }
                let falloff = (-(std::f64::consts::LN_2) * (psi_deg / CORNER_HALF_POWER_ANGLE_DEG).powi(2)).exp();
                shape.peak_rcs_m2(edge_m, wavelength_m) * falloff
            }
        }
    }

    /// The scattering (phase) centre seen from `viewer`: a sphere's specular point, a corner's
    /// apex (the triple-bounce path is that of a point at the apex), the point itself.
    pub fn phase_centre(&self, viewer: &Vector3<f64>) -> Vector3<f64> {
        match *self {
            PointLike::Isotropic { position, .. } => position,
            PointLike::Sphere { centre, radius_m } => {
                let to_viewer = viewer - centre;
                centre + to_viewer * (radius_m / to_viewer.norm())
            }
            PointLike::Corner { apex, .. } => apex,
        }
    }

    /// The same scatterer moved by the rigid transform `p -> rotation * p + translation`.
    pub fn transformed(&self, rotation: &Rotation3<f64>, translation: &Vector3<f64>) -> PointLike {
        match *self {
            PointLike::Isotropic { position, rcs_m2 } => {
                PointLike::Isotropic { position: rotation * position + translation, rcs_m2 }
            }
            PointLike::Sphere { centre, radius_m } => {
                PointLike::Sphere { centre: rotation * centre + translation, radius_m }
            }
            PointLike::Corner { apex, axis, edge_m, shape } => PointLike::Corner {
                apex: rotation * apex + translation,
                axis: Unit::new_normalize(rotation * axis.into_inner()),
                edge_m,
                shape,
            },
        }
    }

    /// The three orthonormal edge directions of a corner reflector: the rotation that takes
    /// (1, 1, 1) / sqrt 3 to the axis along the shortest arc, applied to x, y and z.
    pub fn corner_edges(axis: &Unit<Vector3<f64>>) -> [Vector3<f64>; 3] {
        let diagonal = Vector3::new(1.0, 1.0, 1.0).normalize();
        let rotation = Rotation3::rotation_between(&diagonal, axis).unwrap_or_else(|| {
            // Exactly opposite: any half turn about an axis perpendicular to the diagonal.
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, -1.0, 0.0)), std::f64::consts::PI)
        });
        [rotation * Vector3::x(), rotation * Vector3::y(), rotation * Vector3::z()]
    }
}

impl Scene {
    pub fn from_toml_str(s: &str) -> Result<Scene, SceneError> {
        let scene: Scene = toml::from_str(s)?;
        scene.validate()?;
        Ok(scene)
    }

    pub fn from_path(p: &Path) -> Result<Scene, SceneError> {
        let text =
            rascene_proto::files::read_text(p).map_err(|source| SceneError::Io { path: p.to_path_buf(), source })?;
        Scene::from_toml_str(&text).map_err(|e| SceneError::InFile { path: p.to_path_buf(), source: Box::new(e) })
    }

    /// A furnished room: back wall 6 m ahead, side walls, floor and ceiling, a metal cabinet and
    /// a few objects of -10 to +15 dBsm (see `hwsim/scenes/default_room.toml`).
    pub fn default_room() -> Scene {
        Scene::from_toml_str(DEFAULT_ROOM_TOML).expect("the built-in default_room.toml is a valid scene")
    }

    /// Nothing but the sensor's own leakage and noise (an anechoic chamber).
    pub fn empty() -> Scene {
        Scene::default()
    }

    /// The same scene seen at board time `time_s` (the board uses it per frame when the scene
    /// has a trajectory).
    pub fn at_time(&self, time_s: f64) -> Scene {
        Scene { sensor_time_s: time_s, ..self.clone() }
    }

    /// The sensor pose at [`Scene::sensor_time_s`]: the trajectory's, or the identity.
    pub fn sensor_pose(&self) -> Pose {
        self.sensor_pose_at(self.sensor_time_s)
    }

    /// The sensor pose at `time_s`: the trajectory's, or the identity.
    pub fn sensor_pose_at(&self, time_s: f64) -> Pose {
        self.trajectory.as_ref().map_or(Pose::identity(), |t| t.pose_at(time_s))
    }

    /// Whether the sensor moves (the board then recomputes the channels every frame).
    pub fn is_moving(&self) -> bool {
        self.trajectory.is_some()
    }

    /// Every planar surface: planes, box faces, room surfaces (world frame) and layers (sensor
    /// frame), in that order.
    pub fn surfaces(&self) -> Vec<Surface> {
        let mut surfaces = Vec::new();
        for plane in &self.planes {
            let (normal, axis_u, axis_v) = Surface::default_axes(Vector3::from(plane.normal));
            let (optics, default_roughness) = match (plane.material, plane.reflection_loss_db) {
                (Some(material), _) => (slab(material, plane.thickness_m), DEFAULT_ROUGHNESS),
                (None, loss_db) => {
                    (SurfaceOptics::FixedReflection { magnitude: 10f64.powf(-loss_db.unwrap_or(0.0) / 20.0) }, 0.0)
                }
            };
            surfaces.push(Surface {
                origin: Vector3::from(plane.point_m),
                normal,
                axis_u,
                axis_v,
                half_extent_m: plane.half_extent_m,
                optics,
                roughness: plane.roughness.unwrap_or(default_roughness),
                frame: SurfaceFrame::World,
            });
        }
        for b in &self.boxes {
            let yaw = Rotation3::from_axis_angle(&Vector3::z_axis(), b.yaw_deg.to_radians());
            let centre = Vector3::from(b.centre_m);
            let half = Vector3::from(b.size_m) / 2.0;
            let axes = [yaw * Vector3::x(), yaw * Vector3::y(), Vector3::z()];
            for (k, sign) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0), (2, -1.0)] {
                let (a, c) = ((k + 1) % 3, (k + 2) % 3);
                surfaces.push(Surface {
                    origin: centre + axes[k] * (sign * half[k]),
                    normal: axes[k] * sign,
                    axis_u: axes[a],
                    axis_v: axes[c],
                    half_extent_m: Some([half[a], half[c]]),
                    optics: slab(b.material, b.thickness_m),
                    roughness: b.roughness.unwrap_or(DEFAULT_ROUGHNESS),
                    frame: SurfaceFrame::World,
                });
            }
        }
        for room in &self.rooms {
            let lo = Vector3::from(room.min_m);
            let hi = Vector3::from(room.max_m);
            let centre = (lo + hi) / 2.0;
            let half = (hi - lo) / 2.0;
            let axes = [Vector3::x(), Vector3::y(), Vector3::z()];
            let faces = [
                (0, -1.0, room.left_material),
                (0, 1.0, room.right_material),
                (1, -1.0, room.back_material),
                (1, 1.0, room.front_material),
                (2, -1.0, room.floor_material),
                (2, 1.0, room.ceiling_material),
            ];
            for (k, side, material) in faces {
                let (a, c) = ((k + 1) % 3, (k + 2) % 3);
                surfaces.push(Surface {
                    origin: centre + axes[k] * (side * half[k]),
                    // Inward: the sensor is inside.
                    normal: axes[k] * -side,
                    axis_u: axes[a],
                    axis_v: axes[c],
                    half_extent_m: Some([half[a], half[c]]),
                    optics: slab(material.unwrap_or(room.material), room.thickness_m),
                    roughness: room.roughness.unwrap_or(DEFAULT_ROUGHNESS),
                    frame: SurfaceFrame::World,
                });
            }
        }
        for layer in &self.layers {
            surfaces.push(Surface {
                origin: Vector3::new(0.0, layer.distance_m, 0.0),
                normal: -Vector3::y(),
                axis_u: Vector3::x(),
                axis_v: Vector3::z(),
                half_extent_m: layer.half_extent_m,
                optics: slab(layer.material, layer.thickness_m),
                // A sheet on the device is smooth and far nearer than the range of interest.
                roughness: 0.0,
                frame: SurfaceFrame::Sensor,
            });
        }
        surfaces
    }

    /// Every point-like scatterer (points, spheres, corner reflectors), world frame.
    pub fn point_likes(&self) -> Vec<PointLike> {
        let mut out: Vec<PointLike> = self
            .points
            .iter()
            .map(|p| PointLike::Isotropic {
                position: Vector3::from(p.position_m),
                rcs_m2: 10f64.powf(p.rcs_dbsm / 10.0),
            })
            .collect();
        out.extend(
            self.spheres.iter().map(|s| PointLike::Sphere { centre: Vector3::from(s.centre_m), radius_m: s.radius_m }),
        );
        out.extend(self.corner_reflectors.iter().map(|c| {
            let apex = Vector3::from(c.apex_m);
            let axis = c.axis.map_or(-apex, Vector3::from);
            PointLike::Corner { apex, axis: Unit::new_normalize(axis), edge_m: c.edge_m, shape: c.shape }
        }));
        out
    }

    /// Checks every value; the error names the key (with its index) and the accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, p) in self.points.iter().enumerate() {
            check_position(&format!("point[{i}].position_m"), p.position_m)?;
            check_range(&format!("point[{i}].rcs_dbsm"), p.rcs_dbsm, RCS_DBSM_RANGE.0, RCS_DBSM_RANGE.1, "dBsm")?;
        }
        for (i, p) in self.planes.iter().enumerate() {
            let key = format!("plane[{i}]");
            check_position(&format!("{key}.point_m"), p.point_m)?;
            check_direction(&format!("{key}.normal"), p.normal)?;
            match (p.reflection_loss_db, p.material) {
                (Some(loss), None) => check_range(
                    &format!("{key}.reflection_loss_db"),
                    loss,
                    REFLECTION_LOSS_DB_RANGE.0,
                    REFLECTION_LOSS_DB_RANGE.1,
                    "dB",
                )?,
                (None, Some(_)) => {}
                _ => {
                    return Err(ConfigError::invalid(
                        format!("{key}.material"),
                        "give exactly one of material (e.g. \"concrete\") or reflection_loss_db (0 to 60 dB)",
                    ))
                }
            }
            if p.thickness_m.is_some() && p.material.is_none() {
                return Err(ConfigError::invalid(format!("{key}.thickness_m"), "needs a material"));
            }
            check_slab(&key, p.thickness_m, p.roughness)?;
            if let Some(extent) = p.half_extent_m {
                check_half_sizes(&format!("{key}.half_extent_m"), &extent)?;
            }
        }
        for (i, s) in self.spheres.iter().enumerate() {
            check_position(&format!("sphere[{i}].centre_m"), s.centre_m)?;
            check_range(&format!("sphere[{i}].radius_m"), s.radius_m, 0.005, 10.0, "m")?;
        }
        for (i, c) in self.corner_reflectors.iter().enumerate() {
            check_position(&format!("corner_reflector[{i}].apex_m"), c.apex_m)?;
            check_range(&format!("corner_reflector[{i}].edge_m"), c.edge_m, 0.005, 2.0, "m")?;
            match c.axis {
                Some(axis) => check_direction(&format!("corner_reflector[{i}].axis"), axis)?,
                None if Vector3::from(c.apex_m).norm() < 1e-6 => {
                    return Err(ConfigError::invalid(
                        format!("corner_reflector[{i}].axis"),
                        "required when the apex is at the origin (the default axis points at the origin)",
                    ))
                }
                None => {}
            }
        }
        for (i, b) in self.boxes.iter().enumerate() {
            let key = format!("box[{i}]");
            check_position(&format!("{key}.centre_m"), b.centre_m)?;
            check_half_sizes(&format!("{key}.size_m"), &b.size_m)?;
            check_range(&format!("{key}.yaw_deg"), b.yaw_deg, -360.0, 360.0, "deg")?;
            check_slab(&key, b.thickness_m, b.roughness)?;
        }
        for (i, r) in self.rooms.iter().enumerate() {
            let key = format!("room[{i}]");
            check_position(&format!("{key}.min_m"), r.min_m)?;
            check_position(&format!("{key}.max_m"), r.max_m)?;
            if !(0..3).all(|k| r.max_m[k] > r.min_m[k]) {
                return Err(ConfigError::out_of_range(
                    format!("{key}.max_m"),
                    format!("{:?}", r.max_m),
                    format!("above min_m = {:?} on every axis", r.min_m),
                ));
            }
            check_slab(&key, r.thickness_m, r.roughness)?;
        }
        for (i, l) in self.layers.iter().enumerate() {
            let key = format!("layer[{i}]");
            check_range(&format!("{key}.distance_m"), l.distance_m, 0.01, 10.0, "m")?;
            check_slab(&key, l.thickness_m, None)?;
            if let Some(extent) = l.half_extent_m {
                check_half_sizes(&format!("{key}.half_extent_m"), &extent)?;
            }
        }
        check_range(
            "clutter.spacing_m",
            self.clutter.spacing_m,
            CLUTTER_SPACING_M_RANGE.0,
            CLUTTER_SPACING_M_RANGE.1,
            "m",
        )?;
        if self.clutter.enabled {
            self.check_clutter_cost()?;
        }
        if let Some(trajectory) = &self.trajectory {
            trajectory.validate()?;
        }
        Ok(())
    }
}

impl Scene {
    /// The simulation holds every clutter scatterer for every Tx/Rx pair: a scene whose rough
    /// surfaces need more than [`MAX_CLUTTER_SCATTERERS`] is refused in validation, with the
    /// spacing that fits, rather than failing on the allocation when the board starts.
    fn check_clutter_cost(&self) -> Result<(), ConfigError> {
        let spacing = self.clutter.spacing_m;
        let (mut scatterers, mut area_m2) = (0u64, 0.0);
        for s in self.surfaces() {
            if let (Some((nu, nv)), Some([a, b])) = (s.clutter_grid(spacing), s.half_extent_m) {
                scatterers += nu as u64 * nv as u64;
                area_m2 += 4.0 * a * b;
            }
        }
        if scatterers > MAX_CLUTTER_SCATTERERS {
            let fitting = (area_m2 / MAX_CLUTTER_SCATTERERS as f64).sqrt();
            return Err(ConfigError::out_of_range(
                "clutter.spacing_m",
                format!("{spacing}"),
                format!(
                    "a spacing at which the scene's rough surfaces ({area_m2:.0} m^2) take at most \
                     {MAX_CLUTTER_SCATTERERS} clutter scatterers: at least {:.2} m here (this one needs {scatterers}), \
                     or roughness = 0 on the largest surfaces, or [clutter] enabled = false",
                    (fitting * 100.0).ceil() / 100.0
                ),
            ));
        }
        Ok(())
    }
}

fn slab(material: Material, thickness_m: Option<f64>) -> SurfaceOptics {
    SurfaceOptics::Slab { material, thickness_m: thickness_m.unwrap_or(material.default_thickness_m()) }
}

fn check_slab(key: &str, thickness_m: Option<f64>, roughness: Option<f64>) -> Result<(), ConfigError> {
    if let Some(t) = thickness_m {
        check_range(&format!("{key}.thickness_m"), t, THICKNESS_M_RANGE.0, THICKNESS_M_RANGE.1, "m")?;
    }
    if let Some(s) = roughness {
        check_range(&format!("{key}.roughness"), s, ROUGHNESS_RANGE.0, ROUGHNESS_RANGE.1, "")?;
    }
    Ok(())
}

fn check_half_sizes(key: &str, sizes: &[f64]) -> Result<(), ConfigError> {
    if !sizes.iter().all(|&a| a > 0.0 && a <= MAX_SCENE_DISTANCE_M) {
        return Err(ConfigError::out_of_range(
            key,
            format!("{sizes:?}"),
            format!("sizes above 0 and up to {MAX_SCENE_DISTANCE_M} m"),
        ));
    }
    Ok(())
}

fn check_direction(key: &str, n: [f64; 3]) -> Result<(), ConfigError> {
    let norm = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if !(norm.is_finite() && norm > 1e-9) {
        return Err(ConfigError::out_of_range(key, format!("{n:?}"), "a finite, non-zero vector"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {

    #[test]
    fn a_scene_whose_clutter_would_not_fit_is_refused_with_the_spacing_that_does() {
        let scatterers = |scene: &Scene| -> u64 {
            scene
                .surfaces()
                .iter()
                .filter_map(|s| s.clutter_grid(scene.clutter.spacing_m))
                .map(|(nu, nv)| (nu * nv) as u64)
                .sum()
        };
        let office = Scene::from_path(&Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes/office.toml")).unwrap();
        let office_cost = scatterers(&office);
        eprintln!("scenes/office.toml: {office_cost} clutter scatterers");
        assert!((1_000..MAX_CLUTTER_SCATTERERS / 4).contains(&office_cost), "the office needs {office_cost}");
        // 120 x 120 x 10 m at 0.02 m: 84 million scatterers, some 1.6 GB when the board starts.
        let hall = "[[room]]\nmin_m = [-60.0, -60.0, -5.0]\nmax_m = [60.0, 60.0, 5.0]\nmaterial = \"concrete\"\n\
                    [clutter]\nspacing_m = 0.02\n";
        let e = Scene::from_toml_str(hall).unwrap_err().to_string();
        assert!(
            e.contains("clutter.spacing_m") && e.contains("at most 250000") && e.contains("at least 0.37 m"),
            "{e}"
        );
        let fitting = hall.replace("0.02", "0.37");
        let scene = Scene::from_toml_str(&fitting).unwrap();
        assert!(scatterers(&scene) <= MAX_CLUTTER_SCATTERERS, "{}", scatterers(&scene));
        let off = hall.to_string() + "enabled = false\n";
        Scene::from_toml_str(&off).unwrap();
    }
    use super::*;

    #[test]
    fn parses_the_documented_point_syntax() {
        let s = Scene::from_toml_str("[[point]]\nposition_m = [1.0, 3.0, -0.5]\nrcs_dbsm = 0.0\n").unwrap();
        assert_eq!(s.points, vec![PointTarget { position_m: [1.0, 3.0, -0.5], rcs_dbsm: 0.0 }]);
        assert!(s.planes.is_empty());
    }

    #[test]
    fn parses_planes_with_and_without_extent() {
        let s = Scene::from_toml_str(
            "[[plane]]\npoint_m = [0, 6, 0]\nnormal = [0, -1, 0]\nreflection_loss_db = 8\n\
             [[plane]]\npoint_m = [0, 0, -1.5]\nnormal = [0, 0, 2]\nreflection_loss_db = 0\nhalf_extent_m = [2, 3]\n",
        )
        .unwrap();
        assert_eq!(s.planes.len(), 2);
        assert_eq!(s.planes[0].half_extent_m, None);
        assert_eq!(s.planes[1].half_extent_m, Some([2.0, 3.0]));
        assert_eq!(s.planes[1].normal, [0.0, 0.0, 2.0]);
    }

    #[test]
    fn unknown_key_error_names_the_key() {
        let e = Scene::from_toml_str("[[point]]\nposition_m = [1, 2, 3]\nrcs_dbsm = 0\ncolour = \"red\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("colour"), "{e}");
        let e = Scene::from_toml_str("[[pointt]]\nposition_m = [1, 2, 3]\n").unwrap_err().to_string();
        assert!(e.contains("pointt"), "{e}");
    }

    #[test]
    fn out_of_range_error_names_key_and_range() {
        let e = Scene::from_toml_str(
            "[[point]]\nposition_m = [1, 2, 3]\nrcs_dbsm = 0\n[[point]]\nposition_m = [1, 2, 3]\nrcs_dbsm = 55\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("point[1].rcs_dbsm") && e.contains("-80 to 40 dBsm"), "{e}");
        let e = Scene::from_toml_str("[[point]]\nposition_m = [0, 200, 0]\nrcs_dbsm = 0\n").unwrap_err().to_string();
        assert!(e.contains("point[0].position_m") && e.contains("within 100 m"), "{e}");
        let e = Scene::from_toml_str("[[plane]]\npoint_m = [0, 6, 0]\nnormal = [0, 0, 0]\nreflection_loss_db = 8\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("plane[0].normal") && e.contains("non-zero"), "{e}");
        let e = Scene::from_toml_str("[[plane]]\npoint_m = [0, 6, 0]\nnormal = [0, 1, 0]\nreflection_loss_db = -3\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("plane[0].reflection_loss_db") && e.contains("0 to 60 dB"), "{e}");
        let e = Scene::from_toml_str(
            "[[plane]]\npoint_m = [0, 6, 0]\nnormal = [0, 1, 0]\nreflection_loss_db = 3\nhalf_extent_m = [1, 0]\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("plane[0].half_extent_m"), "{e}");
    }

    #[test]
    fn missing_required_key_is_an_error() {
        let e = Scene::from_toml_str("[[point]]\nposition_m = [1, 2, 3]\n").unwrap_err().to_string();
        assert!(e.contains("rcs_dbsm"), "{e}");
    }

    #[test]
    fn file_errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("rascene-hwsim-scene-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad_scene.toml");
        std::fs::write(&path, "[[point]]\nposition_m = [1, 2, 3]\nrcs_dbsm = 99\n").unwrap();
        let e = Scene::from_path(&path).unwrap_err().to_string();
        assert!(e.contains("bad_scene.toml") && e.contains("point[0].rcs_dbsm"), "{e}");
        let e = Scene::from_path(&dir.join("missing.toml")).unwrap_err().to_string();
        assert!(e.contains("missing.toml"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
