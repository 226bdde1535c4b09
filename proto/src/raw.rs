//! The raw sensing data, for offline reprocessing (documented in `proto/MESSAGES.md`), published
//! when `[outputs.raw] enabled`:
//! - `<prefix>/raw`: every frame's Rx burst as the ADC delivered it, with the exact X(k) of
//!   every sensing symbol (payload or the fill pattern, any schedule), user header
//!   [`RawFrameHeader`], payload `[u8]`;
//! - `<prefix>/calibration`: the calibration in effect, the calibration file's bytes
//!   (`CALIBRATION.md`), user header [`CalibrationHeader`], history 1: published at start and at
//!   every reload, so that a recorder joining late gets it at once.
//!
//! - `<prefix>/config`: the sections of the daemon's configuration the pipeline and its outputs
//!   are built from, as TOML, user header [`ConfigHeader`], history 1, published at start.
//!
//! The Rx burst, the X, the calibration and those sections are everything the pipeline reads:
//! reprocessing them reproduces the radio frame bit for bit.

use crate::radio_frame::{FrameStamp, OutputQos};
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RASR".
pub const MAGIC: u32 = 0x5241_5352;
pub const VERSION: u32 = 1;
/// "RSCL".
pub const CALIBRATION_MAGIC: u32 = 0x5253_434C;
pub const CALIBRATION_VERSION: u32 = 1;

/// Service name suffixes; the full names are `<prefix>/raw` and `<prefix>/calibration`.
pub const RAW_SERVICE: &str = "raw";
pub const CALIBRATION_SERVICE: &str = "calibration";
pub const CONFIG_SERVICE: &str = "config";
/// "RSCF".
pub const CONFIG_MAGIC: u32 = 0x5253_4346;
pub const CONFIG_VERSION: u32 = 1;

/// A raw frame is 3.17 MB (Rx burst and X): fewer subscribers and buffered samples than the
/// radio frame (a recorder or two), so the shared memory holds 27 of them, 86 MB.
pub const RAW_QOS: OutputQos = OutputQos {
    history_size: 1,
    subscriber_max_buffer_size: 4,
    max_subscribers: 4,
    max_publishers: crate::radio_frame::qos::MAX_PUBLISHERS,
    max_listeners: 4,
};

/// The calibration changes rarely; a late subscriber gets the one in effect (history 1).
pub const CALIBRATION_QOS: OutputQos = OutputQos {
    history_size: 1,
    subscriber_max_buffer_size: 2,
    max_subscribers: 8,
    max_publishers: crate::radio_frame::qos::MAX_PUBLISHERS,
    max_listeners: 8,
};

crate::described_struct! {
    #[type_name("rascene::RawFrameHeader")]
    /// The header of every raw frame. 136 bytes, alignment 8, field order fixed. Bytes 8..96
    /// (sequence to orientation) are the radio frame's, at the same offsets.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct RawFrameHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The radio frame's stamp (sequence, timestamps, flags, pose), copied from its header.
        pub stamp: FrameStamp,
        /// Payload bytes: `rx_bytes + 8 * sent_symbols * valid_subcarriers`.
        pub number_of_elements: u32,
        /// The Rx burst at the start of the payload: int16 I, int16 Q interleaved, little-endian,
        /// `symbols * samples_per_symbol` samples.
        pub rx_bytes: u32,
        pub symbols: u32,
        /// FFT size plus cyclic prefix.
        pub samples_per_symbol: u32,
        /// `symbols`: the exact X of every symbol follows the burst, `valid_subcarriers` complex
        /// values per symbol, f32 re then im, the fill pattern's too. 0 only in recordings made
        /// before the X was always written: the fill pattern (`rascene_proto::modulation`).
        pub sent_symbols: u32,
        pub valid_subcarriers: u32,
        /// 0 one-hot, 1 Hadamard.
        pub schedule: u32,
        /// [`CalibrationHeader::crc32`] of the calibration the frame was processed with; 0 none.
        pub calibration_crc32: u32,
        /// I or Q samples at the ADC limits.
        pub clipped_samples: u32,
        pub reserved: u32,
    }
}

impl Default for RawFrameHeader {
    fn default() -> Self {
        RawFrameHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            number_of_elements: 0,
            rx_bytes: 0,
            symbols: 0,
            samples_per_symbol: 0,
            sent_symbols: 0,
            valid_subcarriers: 0,
            schedule: 0,
            calibration_crc32: 0,
            clipped_samples: 0,
            reserved: 0,
        }
    }
}

impl RawFrameHeader {
    /// The payload bytes of a frame that sent `sent_symbols` symbols of exact X.
    pub fn payload_bytes(rx_bytes: usize, sent_symbols: usize, valid_subcarriers: usize) -> usize {
        rx_bytes + 8 * sent_symbols * valid_subcarriers
    }
}

crate::described_struct! {
    #[type_name("rascene::ConfigHeader")]
    /// The header of `<prefix>/config`. 24 bytes, alignment 8, field order fixed.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ConfigHeader {
        /// [`CONFIG_MAGIC`].
        pub magic: u32,
        /// [`CONFIG_VERSION`].
        pub version: u32,
        /// When the daemon started with it, CLOCK_REALTIME, ns.
        pub sys_timestamp_ns: u64,
        /// Bytes of TOML in the payload (UTF-8).
        pub number_of_elements: u32,
        /// CRC-32 (IEEE) of those bytes.
        pub crc32: u32,
    }
}

impl Default for ConfigHeader {
    fn default() -> Self {
        ConfigHeader {
            magic: CONFIG_MAGIC,
            version: CONFIG_VERSION,
            sys_timestamp_ns: 0,
            number_of_elements: 0,
            crc32: 0,
        }
    }
}

crate::described_struct! {
    #[type_name("rascene::CalibrationHeader")]
    /// The header of the calibration in effect. 40 bytes, alignment 8, field order fixed.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct CalibrationHeader {
        /// [`CALIBRATION_MAGIC`].
        pub magic: u32,
        /// [`CALIBRATION_VERSION`].
        pub version: u32,
        /// Calibrations published since the daemon started, from 0.
        pub sequence: u64,
        /// When it took effect, CLOCK_REALTIME, ns.
        pub sys_timestamp_ns: u64,
        /// The first radio frame processed with it (0 at start: every frame).
        pub first_frame: u64,
        /// Bytes of the calibration file in the payload; 0 when the daemon runs uncalibrated.
        pub number_of_elements: u32,
        /// CRC-32 (IEEE) of those bytes; 0 when uncalibrated. Raw frames name their calibration by it.
        pub crc32: u32,
    }
}

impl Default for CalibrationHeader {
    fn default() -> Self {
        CalibrationHeader {
            magic: CALIBRATION_MAGIC,
            version: CALIBRATION_VERSION,
            sequence: 0,
            sys_timestamp_ns: 0,
            first_frame: 0,
            number_of_elements: 0,
            crc32: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::radio_frame::RadioFrameHeader;

    #[test]
    fn layouts_are_the_documented_ones() {
        assert_eq!((std::mem::size_of::<RawFrameHeader>(), std::mem::align_of::<RawFrameHeader>()), (136, 8));
        assert_eq!((std::mem::size_of::<CalibrationHeader>(), std::mem::align_of::<CalibrationHeader>()), (40, 8));
        assert_eq!(
            std::mem::offset_of!(RawFrameHeader, stamp.sequence),
            std::mem::offset_of!(RadioFrameHeader, stamp.sequence)
        );
        assert_eq!(
            std::mem::offset_of!(RawFrameHeader, stamp.orientation_xyzw),
            std::mem::offset_of!(RadioFrameHeader, stamp.orientation_xyzw)
        );
        assert_eq!(std::mem::offset_of!(RawFrameHeader, calibration_crc32), 124);
    }
}
