//! Real data: the ground truth of a rascene recording from a LiDAR recorded beside it.
//!
//! The LiDAR's MCAP holds `foxglove.PointCloud` messages (protobuf, as Foxglove's and
//! ouster-ros's Foxglove bridge write them), each stamped on the clock the daemon's frames are
//! (`sys_timestamp_ns`, CLOCK_REALTIME disciplined by PTP on the device). For each window's
//! reference keyframe the scan nearest in time (within `max_offset`) is carried into the
//! sensor's frame by the extrinsic (the LiDAR's pose in the sensor frame, measured once on the
//! rig) and becomes a truth of source LiDAR (`truth::from_points`). ROS 2
//! `sensor_msgs/PointCloud2` (CDR) is not read yet: convert it to `foxglove.PointCloud` first.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use foxglove::messages::{packed_element_field::NumericType, PointCloud};
use foxglove::Decode;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use rascene_cli::recording::{ReadMode, RecordingReader};
use rascene_dsp::fusion::FusionConfig;

use crate::build::add_ground_truth;
use crate::truth::{self};
use crate::DatasetError;

/// The schema name of the point clouds read.
pub const POINT_CLOUD_SCHEMA: &str = "foxglove.PointCloud";

/// The LiDAR's pose in the sensor frame: `p_sensor = sensor_from_lidar * p_lidar`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Extrinsic {
    pub sensor_from_lidar: Isometry3<f64>,
}

impl Extrinsic {
    /// "x,y,z,qx,qy,qz,qw": the LiDAR's origin in the sensor frame (m) and its orientation
    /// (a unit quaternion, LiDAR axes to sensor axes).
    pub fn parse(text: &str) -> Result<Extrinsic, DatasetError> {
        let bad = |why: String| {
            DatasetError::Invalid(format!(
                "--extrinsic {text:?}: {why}; accepted x,y,z,qx,qy,qz,qw (m, unit quaternion)"
            ))
        };
        let values: Vec<f64> = text
            .split(',')
            .map(|v| v.trim().parse::<f64>().map_err(|e| bad(format!("{v:?}: {e}"))))
            .collect::<Result<_, _>>()?;
        let [x, y, z, qx, qy, qz, qw]: [f64; 7] =
            values.as_slice().try_into().map_err(|_| bad(format!("{} values", values.len())))?;
        let q = Quaternion::new(qw, qx, qy, qz);
        if !values.iter().all(|v| v.is_finite()) || (q.norm() - 1.0).abs() > 1e-3 {
            return Err(bad(format!("the quaternion's norm is {:.4}", q.norm())));
        }
        Ok(Extrinsic {
            sensor_from_lidar: Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_quaternion(q)),
        })
    }
}

/// One LiDAR scan: its time (ns, the shared clock) and its points in the LiDAR's frame.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarScan {
    pub time_ns: u64,
    pub points: Vec<[f32; 3]>,
}

/// The scans of the `foxglove.PointCloud` channels of `path` (of `topic` only, if given), in
/// time order. A cloud's `pose` (its origin in its frame) is applied; x, y and z must be
/// float32 or float64 fields.
pub fn read_scans(path: &Path, topic: Option<&str>) -> Result<Vec<LidarScan>, DatasetError> {
    let mut reader = RecordingReader::open(path, ReadMode::Strict)?;
    let mut scans = Vec::new();
    let mut failure = None;
    reader.for_each_message(|message| {
        let is_cloud = message.channel.schema.as_ref().is_some_and(|s| s.name == POINT_CLOUD_SCHEMA);
        if !is_cloud || topic.is_some_and(|t| t != message.channel.topic) {
            return Ok(ControlFlow::Continue(()));
        }
        let where_ = || format!("{}: {} message {}", path.display(), message.channel.topic, message.sequence);
        match PointCloud::decode(&message.data[..]) {
            Ok(cloud) => match scan_of(&cloud, message.publish_time) {
                Ok(scan) => scans.push(scan),
                Err(why) => failure = Some(DatasetError::Invalid(format!("{}: {why}", where_()))),
            },
            Err(e) => failure = Some(DatasetError::Invalid(format!("{}: not a foxglove.PointCloud: {e}", where_()))),
        }
        Ok(if failure.is_some() { ControlFlow::Break(()) } else { ControlFlow::Continue(()) })
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    if scans.is_empty() {
        return Err(DatasetError::Invalid(format!(
            "{}: no {POINT_CLOUD_SCHEMA} messages{}",
            path.display(),
            topic.map_or(String::new(), |t| format!(" on {t}"))
        )));
    }
    scans.sort_by_key(|s| s.time_ns);
    Ok(scans)
}

fn scan_of(cloud: &PointCloud, publish_time_ns: u64) -> Result<LidarScan, String> {
    let time_ns =
        cloud.timestamp.as_ref().map_or(publish_time_ns, |t| t.sec() as u64 * 1_000_000_000 + t.nsec() as u64);
    let field = |name: &str| -> Result<(usize, usize), String> {
        let f = cloud.fields.iter().find(|f| f.name == name).ok_or_else(|| format!("no field {name:?}"))?;
        let size = match NumericType::try_from(f.r#type) {
            Ok(NumericType::Float32) => 4,
            Ok(NumericType::Float64) => 8,
            other => return Err(format!("field {name:?} is {other:?}; accepted float32 or float64")),
        };
        Ok((f.offset as usize, size))
    };
    let axes = [field("x")?, field("y")?, field("z")?];
    let stride = cloud.point_stride as usize;
    if stride == 0 || axes.iter().any(|&(offset, size)| offset + size > stride) {
        return Err(format!("point_stride {stride} does not hold the x, y, z fields"));
    }
    let origin = cloud.pose.as_ref().map_or(Isometry3::identity(), |pose| {
        let p = pose.position.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let q = pose.orientation.as_ref().map_or([0.0, 0.0, 0.0, 1.0], |q| [q.x, q.y, q.z, q.w]);
        rascene_dsp::keyframe_window::isometry(p, q)
    });
    let data = &cloud.data[..];
    let mut points = Vec::with_capacity(data.len() / stride);
    for point in data.chunks_exact(stride) {
        let value = |(offset, size): (usize, usize)| -> f64 {
            let b = &point[offset..offset + size];
            if size == 4 {
                f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64
            } else {
                f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])
            }
        };
        let p = Point3::new(value(axes[0]), value(axes[1]), value(axes[2]));
        if p.coords.iter().all(|c| c.is_finite()) {
            let q = origin * p;
            points.push([q.x as f32, q.y as f32, q.z as f32]);
        }
    }
    Ok(LidarScan { time_ns, points })
}

/// What [`add_lidar_truth`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct LidarTruthSummary {
    pub windows: u64,
    pub truths: u64,
    /// Reference keyframes without a scan within the offset (no truth written for them).
    pub unmatched: u64,
    /// The largest |scan time - keyframe time| used, ns.
    pub largest_offset_ns: u64,
}

/// Where [`add_lidar_truth`] takes the truth from.
#[derive(Debug, Clone, Copy)]
pub struct LidarTruthOptions<'a> {
    /// In time order ([`read_scans`]).
    pub scans: &'a [LidarScan],
    pub extrinsic: Extrinsic,
    /// The largest |scan time - keyframe time| accepted, ns.
    pub max_offset_ns: u64,
    /// Whose rays the depth map follows.
    pub fusion: &'a FusionConfig,
}

/// Copies `recording` into `output` with the truth of every window's reference keyframe from
/// the nearest scan within the offset, carried into the sensor frame by the extrinsic.
pub fn add_lidar_truth(
    recording: &Path,
    output: &Path,
    force: bool,
    options: &LidarTruthOptions<'_>,
    metadata: BTreeMap<String, String>,
) -> Result<LidarTruthSummary, DatasetError> {
    let scans = options.scans;
    let (mut unmatched, mut largest_offset_ns) = (0, 0);
    let (windows, truths) = add_ground_truth(recording, output, force, options.fusion, metadata, |stamp, layout| {
        let time = stamp.sys_timestamp_ns;
        let after = scans.partition_point(|s| s.time_ns < time);
        let nearest = [after.checked_sub(1), Some(after)]
            .into_iter()
            .flatten()
            .filter_map(|i| scans.get(i))
            .min_by_key(|s| s.time_ns.abs_diff(time));
        let Some(scan) = nearest.filter(|s| s.time_ns.abs_diff(time) <= options.max_offset_ns) else {
            unmatched += 1;
            return Ok(None);
        };
        largest_offset_ns = largest_offset_ns.max(scan.time_ns.abs_diff(time));
        let points: Vec<[f32; 3]> = scan
            .points
            .iter()
            .map(|p| {
                let q = options.extrinsic.sensor_from_lidar * Point3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        truth::from_points(&points, stamp, layout).map(Some)
    })?;
    Ok(LidarTruthSummary { windows, truths, unmatched, largest_offset_ns })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_extrinsic_is_parsed_or_refused_naming_the_format() {
        let e = Extrinsic::parse("0.1, 0, -0.05, 0, 0, 0.7071068, 0.7071068").unwrap();
        let p = e.sensor_from_lidar * Point3::new(1.0, 0.0, 0.0);
        assert!((p - Point3::new(0.1, 1.0, -0.05)).norm() < 1e-6, "{p}");
        for bad in ["1,2,3", "0,0,0,0,0,0,2", "0,0,0,0,0,0,x"] {
            let e = Extrinsic::parse(bad).unwrap_err().to_string();
            assert!(e.contains("accepted x,y,z,qx,qy,qz,qw"), "{e}");
        }
    }
}
