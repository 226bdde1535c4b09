//! Real data: the ground truth of a rascene recording from a LiDAR recorded beside it.
//!
//! The LiDAR's MCAP holds `foxglove.PointCloud` messages (protobuf) or ROS 2
//! `sensor_msgs/msg/PointCloud2` (CDR, as `ros2 bag record` writes ouster-ros's `/ouster/points`),
//! each stamped on the clock the daemon's frames are
//! (`sys_timestamp_ns`, CLOCK_REALTIME disciplined by PTP on the device). For each window's
//! reference keyframe the scan nearest in time (within `max_offset`) is carried into the
//! sensor's frame by the extrinsic (the LiDAR's pose in the sensor frame, measured once on the
//! rig) and becomes a truth of source LiDAR (`truth::from_points`). A point at the origin or with
//! a non-finite coordinate is no return (ouster-ros fills an organised cloud's missing returns
//! with zeros) and is left out.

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

/// The schema names of the point clouds read.
pub const POINT_CLOUD_SCHEMA: &str = "foxglove.PointCloud";
pub const POINT_CLOUD2_SCHEMA: &str = "sensor_msgs/msg/PointCloud2";

/// ROS 2 `sensor_msgs/msg/PointCloud2`, field for field, as CDR carries it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PointCloud2 {
    pub header: RosHeader,
    pub height: u32,
    pub width: u32,
    pub fields: Vec<RosPointField>,
    pub is_bigendian: bool,
    pub point_step: u32,
    pub row_step: u32,
    pub data: Vec<u8>,
    pub is_dense: bool,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RosHeader {
    pub stamp: RosTime,
    pub frame_id: String,
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RosTime {
    pub sec: i32,
    pub nanosec: u32,
}

/// `sensor_msgs/msg/PointField`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RosPointField {
    pub name: String,
    pub offset: u32,
    /// 7 FLOAT32, 8 FLOAT64 (the others are not coordinates).
    pub datatype: u8,
    pub count: u32,
}

impl RosPointField {
    pub const FLOAT32: u8 = 7;
    pub const FLOAT64: u8 = 8;
}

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

/// The scans of the point cloud channels (`foxglove.PointCloud`, `sensor_msgs/msg/PointCloud2`)
/// of `path` (of `topic` only, if given), in time order, each stamped by its own header (the
/// message's publish time when it has none). The clouds' x, y and z must be float32 or float64.
pub fn read_scans(path: &Path, topic: Option<&str>) -> Result<Vec<LidarScan>, DatasetError> {
    let mut reader = RecordingReader::open(path, ReadMode::Strict)?;
    let mut scans = Vec::new();
    let mut failure = None;
    reader.for_each_message(|message| {
        let Some(schema) = message.channel.schema.as_ref() else { return Ok(ControlFlow::Continue(())) };
        if topic.is_some_and(|t| t != message.channel.topic) {
            return Ok(ControlFlow::Continue(()));
        }
        let where_ = || format!("{}: {} message {}", path.display(), message.channel.topic, message.sequence);
        let scan = match schema.name.as_str() {
            POINT_CLOUD_SCHEMA => PointCloud::decode(&message.data[..])
                .map_err(|e| format!("not a {POINT_CLOUD_SCHEMA}: {e}"))
                .and_then(|cloud| scan_of_foxglove(&cloud, message.publish_time)),
            POINT_CLOUD2_SCHEMA => cdr::deserialize::<PointCloud2>(&message.data)
                .map_err(|e| format!("not a CDR {POINT_CLOUD2_SCHEMA}: {e}"))
                .and_then(|cloud| scan_of_ros(&cloud)),
            _ => return Ok(ControlFlow::Continue(())),
        };
        match scan {
            Ok(scan) => scans.push(scan),
            Err(why) => {
                failure = Some(DatasetError::Invalid(format!("{}: {why}", where_())));
                return Ok(ControlFlow::Break(()));
            }
        }
        Ok(ControlFlow::Continue(()))
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    if scans.is_empty() {
        return Err(DatasetError::Invalid(format!(
            "{}: no {POINT_CLOUD_SCHEMA} or {POINT_CLOUD2_SCHEMA} messages{}",
            path.display(),
            topic.map_or(String::new(), |t| format!(" on {t}"))
        )));
    }
    scans.sort_by_key(|s| s.time_ns);
    Ok(scans)
}

/// Where a coordinate lies in a point's bytes: offset and size (4 or 8, float).
type Axis = (usize, usize);

fn scan_of_foxglove(cloud: &PointCloud, publish_time_ns: u64) -> Result<LidarScan, String> {
    let time_ns =
        cloud.timestamp.as_ref().map_or(publish_time_ns, |t| t.sec() as u64 * 1_000_000_000 + t.nsec() as u64);
    let field = |name: &str| -> Result<Axis, String> {
        let f = cloud.fields.iter().find(|f| f.name == name).ok_or_else(|| format!("no field {name:?}"))?;
        let size = match NumericType::try_from(f.r#type) {
            Ok(NumericType::Float32) => 4,
            Ok(NumericType::Float64) => 8,
            other => return Err(format!("field {name:?} is {other:?}; accepted float32 or float64")),
        };
        Ok((f.offset as usize, size))
    };
    let axes = [field("x")?, field("y")?, field("z")?];
    let origin = cloud.pose.as_ref().map_or(Isometry3::identity(), |pose| {
        let p = pose.position.as_ref().map_or([0.0; 3], |v| [v.x, v.y, v.z]);
        let q = pose.orientation.as_ref().map_or([0.0, 0.0, 0.0, 1.0], |q| [q.x, q.y, q.z, q.w]);
        rascene_dsp::keyframe_window::isometry(p, q)
    });
    let data = &cloud.data[..];
    let points = points_of(data.chunks_exact(stride_of(cloud.point_stride, &axes)?), &axes, false, &origin);
    Ok(LidarScan { time_ns, points })
}

fn scan_of_ros(cloud: &PointCloud2) -> Result<LidarScan, String> {
    let stamp = cloud.header.stamp;
    let time_ns = u64::try_from(stamp.sec).map_err(|_| format!("header.stamp.sec {} before 1970", stamp.sec))?
        * 1_000_000_000
        + stamp.nanosec as u64;
    let field = |name: &str| -> Result<Axis, String> {
        let f = cloud.fields.iter().find(|f| f.name == name).ok_or_else(|| format!("no field {name:?}"))?;
        let size = match f.datatype {
            RosPointField::FLOAT32 => 4,
            RosPointField::FLOAT64 => 8,
            other => return Err(format!("field {name:?} has datatype {other}; accepted 7 (FLOAT32) or 8 (FLOAT64)")),
        };
        Ok((f.offset as usize, size))
    };
    let axes = [field("x")?, field("y")?, field("z")?];
    let stride = stride_of(cloud.point_step, &axes)?;
    let (width, height, row_step) = (cloud.width as usize, cloud.height as usize, cloud.row_step as usize);
    if row_step < width * stride || cloud.data.len() < height * row_step {
        return Err(format!(
            "{} bytes for {height} rows of {width} points ({stride} bytes each, rows {row_step} bytes apart)",
            cloud.data.len()
        ));
    }
    let rows = cloud.data.chunks_exact(row_step.max(1)).take(height);
    let points = points_of(
        rows.flat_map(|row| row[..width * stride].chunks_exact(stride)),
        &axes,
        cloud.is_bigendian,
        &Isometry3::identity(),
    );
    Ok(LidarScan { time_ns, points })
}

fn stride_of(stride: u32, axes: &[Axis; 3]) -> Result<usize, String> {
    let stride = stride as usize;
    if stride == 0 || axes.iter().any(|&(offset, size)| offset + size > stride) {
        return Err(format!("a point of {stride} bytes does not hold its x, y, z fields"));
    }
    Ok(stride)
}

/// The points of `chunks` (one point's bytes each), carried by `origin`; a point with a
/// non-finite coordinate or at the origin is no return and left out.
fn points_of<'a>(
    chunks: impl Iterator<Item = &'a [u8]>,
    axes: &[Axis; 3],
    big_endian: bool,
    origin: &Isometry3<f64>,
) -> Vec<[f32; 3]> {
    let value = |point: &[u8], (offset, size): Axis| -> f64 {
        let b = &point[offset..offset + size];
        match (size, big_endian) {
            (4, false) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (4, true) => f32::from_be_bytes([b[0], b[1], b[2], b[3]]) as f64,
            (_, false) => f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
            (_, true) => f64::from_be_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]),
        }
    };
    chunks
        .filter_map(|point| {
            let p = Point3::new(value(point, axes[0]), value(point, axes[1]), value(point, axes[2]));
            let returned = p.coords.iter().all(|c| c.is_finite()) && p.coords.norm() > 1e-6;
            returned.then(|| {
                let q = origin * p;
                [q.x as f32, q.y as f32, q.z as f32]
            })
        })
        .collect()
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

#[cfg(test)]
mod ros_tests {
    use super::*;

    fn cloud(points: &[[f32; 3]], width: u32, padding: usize) -> PointCloud2 {
        let point_step = 16u32;
        let field = |name: &str, offset| RosPointField {
            name: name.into(),
            offset,
            datatype: RosPointField::FLOAT32,
            count: 1,
        };
        let height = points.len() as u32 / width;
        let row_step = width * point_step + padding as u32;
        let mut data = Vec::new();
        for row in points.chunks(width as usize) {
            for p in row {
                for v in p {
                    data.extend_from_slice(&v.to_le_bytes());
                }
                data.extend_from_slice(&7.5f32.to_le_bytes()); // intensity
            }
            data.extend(std::iter::repeat_n(0xAB, padding));
        }
        PointCloud2 {
            header: RosHeader {
                stamp: RosTime { sec: 1_700_000_000, nanosec: 250_000_000 },
                frame_id: "os_lidar".into(),
            },
            height,
            width,
            fields: vec![field("x", 0), field("y", 4), field("z", 8), field("intensity", 12)],
            is_bigendian: false,
            point_step,
            row_step,
            data,
            is_dense: false,
        }
    }

    #[test]
    fn a_cdr_point_cloud2_reads_its_rows_and_leaves_out_the_missing_returns() {
        // An organised 2 x 2 cloud with padded rows, one missing return filled with zeros.
        let points = [[1.0, 2.0, 3.0], [0.0, 0.0, 0.0], [-1.0, 4.0, 0.5], [0.25, 8.0, -1.0]];
        let message = cdr::serialize::<_, _, cdr::CdrLe>(&cloud(&points, 2, 3), cdr::Infinite).unwrap();
        let read: PointCloud2 = cdr::deserialize(&message).unwrap();
        let scan = scan_of_ros(&read).unwrap();
        assert_eq!(scan.time_ns, 1_700_000_000_250_000_000);
        assert_eq!(scan.points, vec![[1.0, 2.0, 3.0], [-1.0, 4.0, 0.5], [0.25, 8.0, -1.0]]);
    }

    #[test]
    fn a_point_cloud2_without_float_coordinates_is_refused_naming_the_field() {
        let mut c = cloud(&[[1.0, 2.0, 3.0]], 1, 0);
        c.fields[1].datatype = 4;
        let e = scan_of_ros(&c).unwrap_err();
        assert!(e.contains("\"y\" has datatype 4") && e.contains("FLOAT32"), "{e}");
        let mut short = cloud(&[[1.0, 2.0, 3.0]], 1, 0);
        short.data.truncate(10);
        assert!(scan_of_ros(&short).unwrap_err().contains("10 bytes for 1 rows"));
    }
}
