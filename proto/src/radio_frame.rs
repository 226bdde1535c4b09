//! The radio frame published per sensing frame (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service `<prefix>/radio_frame`: payload `[f32]` (the beamformed
//! magnitudes s(range, elevation, azimuth), linear amplitude), user header
//! [`RadioFrameHeader`]; an event service of the same name is notified once per frame.

// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

pub const MAGIC: u32 = 0x5241_5343;
pub const VERSION: u32 = 1;

/// Header bit 0: `position_m` and `orientation_xyzw` hold a valid sensor pose.
pub const FLAG_POSE_VALID: u64 = 1 << 0;
/// Header bit 1: calibration was applied.
pub const FLAG_CALIBRATED: u64 = 1 << 1;
/// Header bit 2: the ADC clipped during this frame.
pub const FLAG_ADC_CLIPPED: u64 = 1 << 2;
/// Header bit 3: part of the frame's samples are missing or invalid (RF was on for only part of
/// the burst, or the burst holds no samples at all): not a measurement of the scene.
pub const FLAG_INCOMPLETE: u64 = 1 << 3;
/// Header bit 4: the frame comes from the simulated board.
pub const FLAG_SIMULATED: u64 = 1 << 4;
/// Header bit 5: the frame's sensing symbols carried payload (`[payload] sensing_symbols`); the
/// CIRs divided by exactly the X(k) they sent.
pub const FLAG_PAYLOAD: u64 = 1 << 5;
/// Header bit 6: RF was off for the whole burst (requested off, or the FPGA watchdog turned it
/// off): the receiver digitised noise only. Not a measurement of the scene.
pub const FLAG_RF_OFF: u64 = 1 << 6;
/// Header bit 7: the system clock was not synchronised (no time daemon disciplined it, as the
/// kernel says) when the frame was stamped: `sys_timestamp_ns` is this host's free-running
/// clock and does not line up with other hosts' sensors. Still a measurement.
pub const FLAG_CLOCK_UNSYNCHRONISED: u64 = 1 << 7;
/// Header bit 8: the board-to-system clock mapping was not settled (fewer than a few frames
/// since the start, or a step of the system clock suspected or just taken): `sys_timestamp_ns`
/// may be off by the scheduling delay of one reading, or by the step. Still a measurement.
pub const FLAG_CLOCK_UNSETTLED: u64 = 1 << 8;
/// Every flag bit with its name, in bit order: the names recordings' schemas (`RECORDING.md`)
/// and the Python mirror (`FrameFlags`, upper case) give them.
pub const FLAG_NAMES: [(u64, &str); 9] = [
    (FLAG_POSE_VALID, "pose_valid"),
    (FLAG_CALIBRATED, "calibrated"),
    (FLAG_ADC_CLIPPED, "adc_clipped"),
    (FLAG_INCOMPLETE, "incomplete"),
    (FLAG_SIMULATED, "simulated"),
    (FLAG_PAYLOAD, "payload"),
    (FLAG_RF_OFF, "rf_off"),
    (FLAG_CLOCK_UNSYNCHRONISED, "clock_unsynchronised"),
    (FLAG_CLOCK_UNSETTLED, "clock_unsettled"),
];

/// The bits that mark a frame that is not a measurement of the scene: a consumer that builds on
/// the scene (fusion, detection, training data, calibration) skips such frames.
pub const FLAGS_NOT_A_MEASUREMENT: u64 = FLAG_INCOMPLETE | FLAG_RF_OFF;

/// Service name suffixes; the full name is `<prefix>/<suffix>`.
pub const RADIO_FRAME_SERVICE: &str = "radio_frame";

/// Quality of service the daemon creates the radio-frame service with by default
/// (`[publish.qos.radio_frame]` changes the subscribers and their buffer). Subscribers `open()`
/// it and must not ask for more.
pub mod qos {
    pub const HISTORY_SIZE: usize = 1;
    /// 400 ms of frames a subscriber may fall behind before it loses the oldest.
    pub const SUBSCRIBER_MAX_BUFFER_SIZE: usize = 4;
    pub const MAX_SUBSCRIBERS: usize = 8;
    /// The daemon's and one relay's (the Zenoh tunnel bridges a service through a publisher
    /// of its own); a second daemon is kept off by the prefix's claim (`ipc::claim_prefix`).
    pub const MAX_PUBLISHERS: usize = 2;
    pub const MAX_LISTENERS: usize = 16;
}

/// The quality of service an output service is created with; subscribers `open()` it and must
/// not ask for more. Safe overflow always: a slow subscriber loses its oldest samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct OutputQos {
    pub history_size: usize,
    pub subscriber_max_buffer_size: usize,
    pub max_subscribers: usize,
    pub max_publishers: usize,
    pub max_listeners: usize,
}

impl OutputQos {
    /// Samples each subscriber may hold at once, for every service.
    pub const SUBSCRIBER_MAX_BORROWED_SAMPLES: usize = 2;
    /// Samples the daemon's publisher may have on loan at once.
    pub const PUBLISHER_MAX_LOANED_SAMPLES: usize = 2;

    /// The samples a publisher's shared memory holds, reserved when it is created (iceoryx2
    /// 0.10 sizes the data segment up front): every subscriber's queue and borrowed samples,
    /// the history and the publisher's own loans.
    pub const fn reserved_samples(&self) -> usize {
        self.max_subscribers * (self.subscriber_max_buffer_size + Self::SUBSCRIBER_MAX_BORROWED_SAMPLES)
            + self.history_size
            + Self::PUBLISHER_MAX_LOANED_SAMPLES
    }

    /// The radio frame's ([`qos`]), which every per-frame output shares.
    pub const RADIO_FRAME: OutputQos = OutputQos {
        history_size: qos::HISTORY_SIZE,
        subscriber_max_buffer_size: qos::SUBSCRIBER_MAX_BUFFER_SIZE,
        max_subscribers: qos::MAX_SUBSCRIBERS,
        max_publishers: qos::MAX_PUBLISHERS,
        max_listeners: qos::MAX_LISTENERS,
    };
}

/// `<prefix>/<suffix>`.
pub fn service_name(prefix: &str, suffix: &str) -> String {
    format!("{prefix}/{suffix}")
}

crate::described_struct! {
    #[type_name("rascene::FrameStamp")]
    /// What every per-frame message says about its radio frame, in the same 88 bytes at byte 8
    /// of every header (at byte 0 of a window slot): which frame, when, whether it is a
    /// measurement, and where the sensor was. A derived output's stamp is its radio frame's,
    /// copied whole. Alignment 8, field order fixed; in the layout tables (MESSAGES.md, Python,
    /// recordings) its fields appear under their own names.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct FrameStamp {
        /// Board frame counter; a gap means frames were lost.
        pub sequence: u64,
        /// Frame start, board clock, ns.
        pub hw_timestamp_ns: u64,
        /// Frame start, CLOCK_REALTIME, ns.
        pub sys_timestamp_ns: u64,
        /// `FLAG_*` bits (bit 0, [`FLAG_POSE_VALID`]: `position_m` and `orientation_xyzw` hold a pose).
        pub flags: u64,
        /// Sensor position in the world frame, m.
        pub position_m: [f64; 3],
        /// Sensor orientation in the world frame, unit quaternion x, y, z, w.
        pub orientation_xyzw: [f64; 4],
    }
}

impl Default for FrameStamp {
    fn default() -> Self {
        FrameStamp {
            sequence: 0,
            hw_timestamp_ns: 0,
            sys_timestamp_ns: 0,
            flags: 0,
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl FrameStamp {
    /// The frame measured the scene: RF was on for its whole burst and its samples are whole
    /// (no bit of [`FLAGS_NOT_A_MEASUREMENT`]).
    pub fn is_measurement(&self) -> bool {
        self.flags & FLAGS_NOT_A_MEASUREMENT == 0
    }
}

crate::described_struct! {
    #[type_name("rascene::RadioFrameHeader")]
    /// The header of every radio frame. 144 bytes, alignment 8, field order fixed.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct RadioFrameHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The frame's sequence, timestamps, flags and pose.
        pub stamp: FrameStamp,
        /// [n_range, n_elevation, n_azimuth]; payload index (r * n_el + e) * n_az + a.
        pub dims: [u32; 3],
        /// n_range * n_elevation * n_azimuth.
        pub number_of_elements: u32,
        /// Centre of range cell r: range_start_m + r * range_step_m.
        pub range_start_m: f32,
        pub range_step_m: f32,
        /// Centre of azimuth cell a: azimuth_start_deg + a * azimuth_step_deg.
        pub azimuth_start_deg: f32,
        pub azimuth_step_deg: f32,
        /// Centre of elevation cell e: elevation_start_deg + e * elevation_step_deg.
        pub elevation_start_deg: f32,
        pub elevation_step_deg: f32,
        /// Median cell magnitude of the frame: a robust noise-floor estimate, same unit as the payload.
        pub noise_floor: f32,
        /// Largest cell magnitude of the frame.
        pub peak: f32,
    }
}

impl Default for RadioFrameHeader {
    fn default() -> Self {
        RadioFrameHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            dims: [0; 3],
            number_of_elements: 0,
            range_start_m: 0.0,
            range_step_m: 0.0,
            azimuth_start_deg: 0.0,
            azimuth_step_deg: 0.0,
            elevation_start_deg: 0.0,
            elevation_step_deg: 0.0,
            noise_floor: 0.0,
            peak: 0.0,
        }
    }
}

impl RadioFrameHeader {
    /// See [`FrameStamp::is_measurement`].
    pub fn is_measurement(&self) -> bool {
        self.stamp.is_measurement()
    }

    /// Payload index of cell (range r, elevation e, azimuth a).
    pub fn index(&self, r: usize, e: usize, a: usize) -> usize {
        (r * self.dims[1] as usize + e) * self.dims[2] as usize + a
    }

    /// (r, e, a) of payload index `i`.
    pub fn cell(&self, i: usize) -> (usize, usize, usize) {
        let n_az = self.dims[2] as usize;
        let n_el = self.dims[1] as usize;
        (i / (n_el * n_az), (i / n_az) % n_el, i % n_az)
    }

    pub fn range_m(&self, r: usize) -> f32 {
        self.range_start_m + r as f32 * self.range_step_m
    }

    pub fn azimuth_deg(&self, a: usize) -> f32 {
        self.azimuth_start_deg + a as f32 * self.azimuth_step_deg
    }

    pub fn elevation_deg(&self, e: usize) -> f32 {
        self.elevation_start_deg + e as f32 * self.elevation_step_deg
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<RadioFrameHeader>(), 144);
        assert_eq!(align_of::<RadioFrameHeader>(), 8);
        let offsets = [
            (offset_of!(RadioFrameHeader, magic), 0),
            (offset_of!(RadioFrameHeader, version), 4),
            (offset_of!(RadioFrameHeader, stamp.sequence), 8),
            (offset_of!(RadioFrameHeader, stamp.hw_timestamp_ns), 16),
            (offset_of!(RadioFrameHeader, stamp.sys_timestamp_ns), 24),
            (offset_of!(RadioFrameHeader, stamp.flags), 32),
            (offset_of!(RadioFrameHeader, stamp.position_m), 40),
            (offset_of!(RadioFrameHeader, stamp.orientation_xyzw), 64),
            (offset_of!(RadioFrameHeader, dims), 96),
            (offset_of!(RadioFrameHeader, number_of_elements), 108),
            (offset_of!(RadioFrameHeader, range_start_m), 112),
            (offset_of!(RadioFrameHeader, range_step_m), 116),
            (offset_of!(RadioFrameHeader, azimuth_start_deg), 120),
            (offset_of!(RadioFrameHeader, azimuth_step_deg), 124),
            (offset_of!(RadioFrameHeader, elevation_start_deg), 128),
            (offset_of!(RadioFrameHeader, elevation_step_deg), 132),
            (offset_of!(RadioFrameHeader, noise_floor), 136),
            (offset_of!(RadioFrameHeader, peak), 140),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_name_is_the_cross_language_one() {
        // SAFETY: type_name only returns the static string given to the derive.
        let name = unsafe { <RadioFrameHeader as iceoryx2::prelude::ZeroCopySend>::type_name() };
        assert_eq!(name, "rascene::RadioFrameHeader");
    }

    #[test]
    fn index_and_cell_are_inverse() {
        let h = RadioFrameHeader { dims: [82, 61, 121], ..Default::default() };
        let i = h.index(24, 40, 80);
        assert_eq!(i, (24 * 61 + 40) * 121 + 80);
        assert_eq!(h.cell(i), (24, 40, 80));
    }
}
