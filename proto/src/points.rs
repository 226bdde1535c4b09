//! The point cloud published per sensing frame (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/points`: payload `[Point]` (the CFAR
//! detections of the radio frame, one per local maximum), user header [`PointsHeader`]; an
//! event service of the same name is notified once per frame. Same QoS as the radio frame
//! ([`crate::radio_frame::qos`]).

use crate::radio_frame::FrameStamp;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RASP".
pub const MAGIC: u32 = 0x5241_5350;
/// 2: [`Point`] gained `flags` (32 bytes).
pub const VERSION: u32 = 2;

/// Service name suffix; the full name is `<prefix>/points`.
pub const POINTS_SERVICE: &str = "points";

crate::described_struct! {
    #[type_name("rascene::Point")]
    /// One detection. 32 bytes, alignment 4, field order fixed.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, Default, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Point {
        /// Sensor-frame position (x right, y boresight, z up), m.
        pub x_m: f32,
        pub y_m: f32,
        pub z_m: f32,
        /// The radio frame's magnitude at the detected cell (same unit, linear amplitude).
        pub intensity: f32,
        /// Range, m, and direction, deg, of the detection (interpolated between cells).
        pub range_m: f32,
        pub azimuth_deg: f32,
        pub elevation_deg: f32,
        /// `POINT_FLAG_*` bits: where the detection lies on the radio frame's grid edge.
        pub flags: u32,
    }
}

/// [`Point::flags`]: detected at the outermost azimuth cell (the grid's first or last). The
/// response peaks there or beyond the grid: the target may lie outside the azimuth span, and
/// `azimuth_deg` is that cell's centre (not interpolated), the grid's limit.
pub const POINT_FLAG_AZIMUTH_EDGE: u32 = 1 << 0;
/// [`Point::flags`]: detected at the outermost elevation cell; `elevation_deg` is that cell's
/// centre, the grid's limit, and the target may lie beyond it.
pub const POINT_FLAG_ELEVATION_EDGE: u32 = 1 << 1;
/// [`Point::flags`]: detected at the first or last range cell of the grid; `range_m` is that
/// cell's centre, the grid's limit, and the target may lie beyond it.
pub const POINT_FLAG_RANGE_EDGE: u32 = 1 << 2;

crate::described_struct! {
    #[type_name("rascene::PointsHeader")]
    /// The header of every point cloud. 112 bytes, alignment 8, field order fixed. Bytes 8..96
    /// (sequence to orientation) are the radio frame's, at the same offsets.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct PointsHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The radio frame's stamp (sequence, timestamps, flags, pose), copied from its header.
        pub stamp: FrameStamp,
        /// Points in the payload.
        pub number_of_elements: u32,
        /// Detections of the frame before the `max_points` limit kept the strongest.
        pub detections: u32,
        /// CFAR threshold above the background power (the lower of the range ring's and the range
        /// reference's, `proto/MESSAGES.md`), dB.
        pub threshold_db: f32,
        /// Cells nearer than this are not searched (the Tx->Rx leakage zone), m.
        pub min_range_m: f32,
    }
}

impl Default for PointsHeader {
    fn default() -> Self {
        PointsHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            number_of_elements: 0,
            detections: 0,
            threshold_db: 0.0,
            min_range_m: 0.0,
        }
    }
}

impl PointsHeader {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::radio_frame::RadioFrameHeader;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn layouts_are_pinned() {
        assert_eq!((size_of::<Point>(), align_of::<Point>()), (32, 4));
        let point = [
            offset_of!(Point, x_m),
            offset_of!(Point, y_m),
            offset_of!(Point, z_m),
            offset_of!(Point, intensity),
            offset_of!(Point, range_m),
            offset_of!(Point, azimuth_deg),
            offset_of!(Point, elevation_deg),
            offset_of!(Point, flags),
        ];
        assert_eq!(point, [0, 4, 8, 12, 16, 20, 24, 28]);
        assert_eq!((size_of::<PointsHeader>(), align_of::<PointsHeader>()), (112, 8));
        let offsets = [
            (offset_of!(PointsHeader, magic), 0),
            (offset_of!(PointsHeader, version), 4),
            (offset_of!(PointsHeader, stamp), 8),
            (offset_of!(PointsHeader, number_of_elements), 96),
            (offset_of!(PointsHeader, detections), 100),
            (offset_of!(PointsHeader, threshold_db), 104),
            (offset_of!(PointsHeader, min_range_m), 108),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
        assert_eq!(
            offset_of!(PointsHeader, stamp.orientation_xyzw),
            offset_of!(RadioFrameHeader, stamp.orientation_xyzw)
        );
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_names_are_the_cross_language_ones() {
        // SAFETY: type_name only returns the static string given to the derive.
        let names = unsafe {
            (
                <Point as iceoryx2::prelude::ZeroCopySend>::type_name(),
                <PointsHeader as iceoryx2::prelude::ZeroCopySend>::type_name(),
            )
        };
        assert_eq!(names, ("rascene::Point", "rascene::PointsHeader"));
    }
}
