//! The stamped sensor pose the daemon reads (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/pose`: payload [`StampedPose`], no user header,
//! no event service. Published by an external process that tracks the sensor (SLAM, motion
//! capture, odometry); `rascened` with `[pose] source = "service"` subscribes and interpolates
//! each frame's pose from it. Either side may start first: both *open or create* the service
//! with the QoS of [`qos`], so whichever comes second opens what the first created.

// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RAST" (stamped).
pub const MAGIC: u32 = 0x5241_5354;
pub const VERSION: u32 = 1;

/// Service name suffix; the full name is `<prefix>/pose`.
pub const POSE_SERVICE: &str = "pose";

/// Flag bit 0: this pose does not continue the previous ones (a relocalisation, a restarted
/// producer). The daemon forgets every earlier pose and never interpolates across it.
pub const FLAG_RESET: u64 = 1 << 0;

/// A pose's quaternion is accepted when its norm is within this of 1 (then normalised).
pub const UNIT_NORM_TOLERANCE: f64 = 1e-3;

/// Quality of service of `<prefix>/pose`. The producer and the daemon both create-or-open the
/// service with exactly these values (iceoryx2 checks an opener's values as minimums, and the
/// overflow behaviour as equal).
pub mod qos {
    /// Safe overflow: a daemon that does not drain loses the oldest poses; the producer never waits.
    pub const SAFE_OVERFLOW: bool = true;
    /// No history: a late subscriber starts from the next pose (frames only need poses of their time).
    pub const HISTORY_SIZE: usize = 0;
    /// Poses buffered per subscriber between two reads. The daemon reads once per frame (100 ms
    /// at 10 frames/s): room for a 1 kHz pose stream with a factor 2.5 to spare.
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 256;
    /// The daemon and a few recorders or viewers.
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// One pose authority: interleaved streams would be rejected as out of order.
    pub const MAX_PUBLISHERS: usize = 1;
}

/// The pose service's port factory.
#[cfg(feature = "ipc")]
pub type PoseService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<iceoryx2::prelude::ipc::Service, StampedPose, ()>;

/// Opens `name` (`<prefix>/pose`), or creates it when nobody has yet, with the QoS of [`qos`]:
/// what a producer (and the daemon) calls, so that start order does not matter.
#[cfg(feature = "ipc")]
pub fn open_or_create_service(
    node: &iceoryx2::prelude::Node<iceoryx2::prelude::ipc::Service>,
    name: &iceoryx2::prelude::ServiceName,
) -> Result<PoseService, iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError> {
    node.service_builder(name)
        .publish_subscribe::<StampedPose>()
        .enable_safe_overflow(qos::SAFE_OVERFLOW)
        .history_size(qos::HISTORY_SIZE)
        .subscriber_max_buffer_size(qos::SUBSCRIBER_MAX_BUFFER_SIZE)
        .max_subscribers(qos::MAX_SUBSCRIBERS)
        .max_publishers(qos::MAX_PUBLISHERS)
        .open_or_create()
}

/// One sensor pose at one instant. 88 bytes, alignment 8, field order fixed.
///
/// The pose maps sensor-frame coordinates (x right, y boresight, z up) into the world frame:
/// `world = position_m + orientation * sensor`, as the radio frame header's pose.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "ipc", derive(iceoryx2::prelude::ZeroCopySend), type_name("rascene::StampedPose"))]
pub struct StampedPose {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`VERSION`].
    pub version: u32,
    /// The producer's counter (not checked by the daemon; for recorders).
    pub sequence: u64,
    /// When the sensor had this pose, on the board clock, ns: the clock of
    /// `RadioFrameHeader::hw_timestamp_ns` (map another clock through a radio frame's
    /// `hw_timestamp_ns` / `sys_timestamp_ns` pair). Strictly increasing.
    pub timestamp_ns: u64,
    /// `FLAG_*` bits.
    pub flags: u64,
    /// Sensor position in the world frame, m.
    pub position_m: [f64; 3],
    /// Sensor orientation in the world frame, unit quaternion x, y, z, w.
    pub orientation_xyzw: [f64; 4],
}

impl Default for StampedPose {
    fn default() -> Self {
        StampedPose {
            magic: MAGIC,
            version: VERSION,
            sequence: 0,
            timestamp_ns: 0,
            flags: 0,
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn layout_is_pinned() {
        assert_eq!(size_of::<StampedPose>(), 88);
        assert_eq!(align_of::<StampedPose>(), 8);
        let offsets = [
            (offset_of!(StampedPose, magic), 0),
            (offset_of!(StampedPose, version), 4),
            (offset_of!(StampedPose, sequence), 8),
            (offset_of!(StampedPose, timestamp_ns), 16),
            (offset_of!(StampedPose, flags), 24),
            (offset_of!(StampedPose, position_m), 32),
            (offset_of!(StampedPose, orientation_xyzw), 56),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_name_is_the_cross_language_one() {
        // SAFETY: type_name only returns the static string given to the derive.
        let name = unsafe { <StampedPose as iceoryx2::prelude::ZeroCopySend>::type_name() };
        assert_eq!(name, "rascene::StampedPose");
    }
}
