//! Sensor motion: the sensor's pose in the world frame over time (`[trajectory]` of a scene).
//!
//! The scene's objects are in the world frame. A pose maps sensor-frame coordinates (x right,
//! y boresight, z up) to the world: `world = position + orientation * sensor`. Without a
//! trajectory the sensor sits at the world origin with identity orientation (world = sensor frame).
//!
//! Time is the board clock (FRAME_TIMESTAMP) in seconds. Two forms:
//!
//! ```toml
//! [trajectory]                                  # waypoints, interpolated
//! [[trajectory.waypoint]]
//! time_s = 0.0
//! position_m = [0.0, 0.0, 0.0]
//! orientation_xyzw = [0.0, 0.0, 0.0, 1.0]       # optional, default identity; normalised
//! [[trajectory.waypoint]]
//! time_s = 4.0
//! position_m = [0.0, 2.0, 0.0]
//! orientation_xyzw = [0.0, 0.0, 0.3826834, 0.9238795]  # 45 deg yaw to the left
//! ```
//!
//! ```toml
//! [trajectory]                                  # constant velocity
//! start_m = [0.0, 0.0, 0.0]
//! velocity_m_s = [0.0, 0.5, 0.0]
//! orientation_xyzw = [0.0, 0.0, 0.0, 1.0]       # optional, fixed
//! ```
//!
//! Between waypoints the position is interpolated linearly and the orientation by quaternion
//! slerp (shortest arc); before the first and after the last waypoint the pose holds.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use rascene_proto::error::check_range;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::world::{check_position, MAX_SCENE_DISTANCE_M};

/// A rigid sensor pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub position_m: Vector3<f64>,
    /// Rotates sensor-frame vectors into the world frame.
    pub orientation: UnitQuaternion<f64>,
}

impl Pose {
    pub fn identity() -> Pose {
        Pose { position_m: Vector3::zeros(), orientation: UnitQuaternion::identity() }
    }

    pub fn new(position_m: [f64; 3], orientation_xyzw: [f64; 4]) -> Pose {
        Pose { position_m: Vector3::from(position_m), orientation: unit_quaternion(orientation_xyzw) }
    }

    /// A world point in the sensor frame.
    pub fn world_to_sensor(&self, world: &Vector3<f64>) -> Vector3<f64> {
        self.orientation.inverse_transform_vector(&(world - self.position_m))
    }

    /// A world direction in the sensor frame.
    pub fn world_direction_to_sensor(&self, world: &Vector3<f64>) -> Vector3<f64> {
        self.orientation.inverse_transform_vector(world)
    }

    /// A sensor-frame direction in the world frame.
    pub fn sensor_direction_to_world(&self, sensor: &Vector3<f64>) -> Vector3<f64> {
        self.orientation.transform_vector(sensor)
    }

    /// The orientation as [x, y, z, w].
    pub fn orientation_xyzw(&self) -> [f64; 4] {
        let q = self.orientation.quaternion();
        [q.i, q.j, q.k, q.w]
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub time_s: f64,
    pub position_m: [f64; 3],
    #[serde(default = "identity_xyzw")]
    pub orientation_xyzw: [f64; 4],
}

/// The sensor's path: waypoints, or a constant velocity from `start_m`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Trajectory {
    #[serde(rename = "waypoint", default, skip_serializing_if = "Vec::is_empty")]
    pub waypoints: Vec<Waypoint>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_m: Option<[f64; 3]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_m_s: Option<[f64; 3]>,
    /// The fixed orientation of a constant-velocity trajectory.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation_xyzw: Option<[f64; 4]>,
}

/// Fastest accepted constant velocity, m/s.
pub const MAX_SPEED_M_S: f64 = 50.0;

fn identity_xyzw() -> [f64; 4] {
    [0.0, 0.0, 0.0, 1.0]
}

fn unit_quaternion(xyzw: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]))
}

fn check_quaternion(key: &str, q: [f64; 4]) -> Result<(), ConfigError> {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if !(q.iter().all(|c| c.is_finite()) && norm > 1e-6) {
        return Err(ConfigError::out_of_range(key, format!("{q:?}"), "a finite, non-zero quaternion [x, y, z, w]"));
    }
    Ok(())
}

impl Trajectory {
    pub fn validate(&self) -> Result<(), ConfigError> {
        let constant_velocity = self.start_m.is_some() || self.velocity_m_s.is_some();
        if constant_velocity != self.waypoints.is_empty() {
            return Err(ConfigError::invalid(
                "trajectory",
                "give either [[trajectory.waypoint]] entries or start_m with velocity_m_s, not both or neither",
            ));
        }
        if constant_velocity {
            let (Some(start), Some(velocity)) = (self.start_m, self.velocity_m_s) else {
                return Err(ConfigError::invalid(
                    "trajectory",
                    "a constant-velocity trajectory needs start_m and velocity_m_s",
                ));
            };
            check_position("trajectory.start_m", start)?;
            let speed = velocity.iter().map(|c| c * c).sum::<f64>().sqrt();
            check_range("trajectory.velocity_m_s (speed)", speed, 0.0, MAX_SPEED_M_S, "m/s")?;
            if let Some(q) = self.orientation_xyzw {
                check_quaternion("trajectory.orientation_xyzw", q)?;
            }
            return Ok(());
        }
        if self.orientation_xyzw.is_some() {
            return Err(ConfigError::invalid(
                "trajectory.orientation_xyzw",
                "only for a constant-velocity trajectory; waypoints carry their own",
            ));
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            check_range(&format!("trajectory.waypoint[{i}].time_s"), w.time_s, 0.0, 1e6, "s")?;
            check_position(&format!("trajectory.waypoint[{i}].position_m"), w.position_m)?;
            check_quaternion(&format!("trajectory.waypoint[{i}].orientation_xyzw"), w.orientation_xyzw)?;
            if i > 0 && w.time_s <= self.waypoints[i - 1].time_s {
                return Err(ConfigError::out_of_range(
                    format!("trajectory.waypoint[{i}].time_s"),
                    w.time_s,
                    format!("later than waypoint[{}] ({} s)", i - 1, self.waypoints[i - 1].time_s),
                ));
            }
        }
        Ok(())
    }

    /// The sensor pose at board time `time_s`.
    pub fn pose_at(&self, time_s: f64) -> Pose {
        if let (Some(start), Some(velocity)) = (self.start_m, self.velocity_m_s) {
            let position = Vector3::from(start) + Vector3::from(velocity) * time_s;
            // Keep a long run inside the scene bounds rather than leaving the validated region.
            let position = if position.norm() > MAX_SCENE_DISTANCE_M {
                position * (MAX_SCENE_DISTANCE_M / position.norm())
            } else {
                position
            };
            return Pose {
                position_m: position,
                orientation: unit_quaternion(self.orientation_xyzw.unwrap_or(identity_xyzw())),
            };
        }
        let Some(first) = self.waypoints.first() else { return Pose::identity() };
        let last = self.waypoints.last().expect("non-empty");
        if time_s <= first.time_s {
            return Pose::new(first.position_m, first.orientation_xyzw);
        }
        if time_s >= last.time_s {
            return Pose::new(last.position_m, last.orientation_xyzw);
        }
        let after = self.waypoints.partition_point(|w| w.time_s <= time_s);
        let (a, b) = (&self.waypoints[after - 1], &self.waypoints[after]);
        let t = (time_s - a.time_s) / (b.time_s - a.time_s);
        let position = Vector3::from(a.position_m).lerp(&Vector3::from(b.position_m), t);
        let qa = unit_quaternion(a.orientation_xyzw);
        let mut qb = unit_quaternion(b.orientation_xyzw);
        // q and -q are the same rotation: interpolate along the shorter arc.
        if qa.coords.dot(&qb.coords) < 0.0 {
            qb = UnitQuaternion::new_unchecked(-qb.into_inner());
        }
        // Equal orientations: try_slerp declines (no defined arc), and the pose is simply qa.
        let orientation = qa.try_slerp(&qb, t, 1e-12).unwrap_or(qa);
        Pose { position_m: position, orientation }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn waypoints_interpolate_linearly_and_by_slerp() {
        let yaw = |deg: f64| {
            let h = deg.to_radians() / 2.0;
            [0.0, 0.0, h.sin(), h.cos()]
        };
        let t = Trajectory {
            waypoints: vec![
                Waypoint { time_s: 1.0, position_m: [0.0, 0.0, 0.0], orientation_xyzw: yaw(0.0) },
                Waypoint { time_s: 3.0, position_m: [2.0, 4.0, 0.0], orientation_xyzw: yaw(90.0) },
            ],
            ..Default::default()
        };
        t.validate().unwrap();
        let p = t.pose_at(1.5);
        assert!((p.position_m - Vector3::new(0.5, 1.0, 0.0)).norm() < 1e-12);
        // A quarter of the way through a 90 deg yaw: 22.5 deg.
        assert!((p.orientation.angle().to_degrees() - 22.5).abs() < 1e-9);
        assert_eq!(t.pose_at(0.0).position_m, Vector3::zeros());
        assert_eq!(t.pose_at(9.0).position_m, Vector3::new(2.0, 4.0, 0.0));
        // Boresight (+y) turned 90 deg to the left is -x.
        let boresight = t.pose_at(3.0).sensor_direction_to_world(&Vector3::new(0.0, 1.0, 0.0));
        assert!((boresight - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn constant_velocity_and_errors() {
        let t =
            Trajectory { start_m: Some([0.0, 1.0, 0.0]), velocity_m_s: Some([0.0, 0.5, 0.0]), ..Default::default() };
        t.validate().unwrap();
        assert!((t.pose_at(2.0).position_m - Vector3::new(0.0, 2.0, 0.0)).norm() < 1e-12);
        let both = Trajectory {
            waypoints: vec![Waypoint { time_s: 0.0, position_m: [0.0; 3], orientation_xyzw: identity_xyzw() }],
            ..t.clone()
        };
        assert!(both.validate().unwrap_err().to_string().contains("trajectory"));
        let backwards = Trajectory {
            waypoints: vec![
                Waypoint { time_s: 2.0, position_m: [0.0; 3], orientation_xyzw: identity_xyzw() },
                Waypoint { time_s: 1.0, position_m: [0.0; 3], orientation_xyzw: [0.0; 4] },
            ],
            ..Default::default()
        };
        let e = backwards.validate().unwrap_err().to_string();
        assert!(e.contains("trajectory.waypoint[1].orientation_xyzw"), "{e}");
    }
}
