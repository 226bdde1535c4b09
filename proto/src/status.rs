//! `<prefix>/status`: the daemon's figures once a second (documented in `proto/MESSAGES.md`).
//!
//! iceoryx2 publish-subscribe service, payload an empty `[u8]` slice, user header
//! [`DaemonStatus`] (the same shape as every other output, so the same subscriber code reads
//! it), plus the event service of the same name. The figures are those of the status line and
//! of `rascene status` (the control socket): frames/s, latency, drops by cause, board faults,
//! RF state, temperature, payload counters.

use crate::radio_frame::OutputQos;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RSTA".
pub const MAGIC: u32 = 0x5253_5441;
/// 2: the run's latency tail (`run_*`) appended. 3: the clocks (`clock_*`, `board_clock_*`)
/// appended.
pub const VERSION: u32 = 3;

/// Service name suffix; the full name is `<prefix>/status`.
pub const STATUS_SERVICE: &str = "status";

/// Flag bits of [`DaemonStatus::flags`].
pub const FLAG_RF_ON: u64 = 1 << 0;
/// RF as the control socket last asked (`rf_off` clears it).
pub const FLAG_RF_REQUESTED: u64 = 1 << 1;
pub const FLAG_CALIBRATED: u64 = 1 << 2;
/// The payload stream runs; the `payload_*` fields count.
pub const FLAG_PAYLOAD: u64 = 1 << 3;
pub const FLAG_SIMULATED: u64 = 1 << 4;
/// Sensing is stopped on request (`rascene stop-sensing`): no radio frames, by design.
pub const FLAG_SENSING_STOPPED: u64 = 1 << 5;
/// The kernel holds the system clock synchronised (a time daemon disciplines it): frames'
/// `sys_timestamp_ns` can be fused with other sensors' on the same time base.
pub const FLAG_CLOCK_SYNCHRONISED: u64 = 1 << 6;
/// The board-to-system clock mapping is settled (enough readings, no step suspected).
pub const FLAG_BOARD_CLOCK_SETTLED: u64 = 1 << 7;

/// A time daemon that disciplines the system clock, found by its process name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSource {
    /// Its bit in [`DaemonStatus::clock_sources`].
    pub bit: u64,
    pub name: &'static str,
    /// Its `/proc/<pid>/comm` (the kernel keeps 15 characters).
    pub comm: &'static str,
    /// A file it keeps while it runs, seen where its process is not (the daemon's unit hides
    /// other users' processes, `ProtectProc=invisible`).
    pub marker: Option<&'static str>,
}

pub const CLOCK_SOURCE_CHRONYD: u64 = 1 << 0;
pub const CLOCK_SOURCE_NTPD: u64 = 1 << 1;
pub const CLOCK_SOURCE_TIMESYNCD: u64 = 1 << 2;
pub const CLOCK_SOURCE_PTP4L: u64 = 1 << 3;
pub const CLOCK_SOURCE_PHC2SYS: u64 = 1 << 4;
pub const CLOCK_SOURCE_TIMEMASTER: u64 = 1 << 5;

/// Every [`ClockSource`] the daemon looks for.
pub const CLOCK_SOURCES: [ClockSource; 6] = [
    ClockSource {
        bit: CLOCK_SOURCE_CHRONYD,
        name: "chronyd",
        comm: "chronyd",
        marker: Some("/run/chrony/chronyd.pid"),
    },
    ClockSource { bit: CLOCK_SOURCE_NTPD, name: "ntpd", comm: "ntpd", marker: Some("/run/ntpd.pid") },
    // Touched at each synchronisation (systemd-timesyncd(8)).
    ClockSource {
        bit: CLOCK_SOURCE_TIMESYNCD,
        name: "systemd-timesyncd",
        comm: "systemd-timesyn",
        marker: Some("/run/systemd/timesync/synchronized"),
    },
    // Its management socket (`uds_address`, default).
    ClockSource { bit: CLOCK_SOURCE_PTP4L, name: "ptp4l", comm: "ptp4l", marker: Some("/var/run/ptp4l") },
    ClockSource { bit: CLOCK_SOURCE_PHC2SYS, name: "phc2sys", comm: "phc2sys", marker: None },
    ClockSource { bit: CLOCK_SOURCE_TIMEMASTER, name: "timemaster", comm: "timemaster", marker: None },
];

/// A late subscriber gets the latest status at once (history 1); a few buffered; monitors,
/// recorders and viewers.
pub const QOS: OutputQos = OutputQos {
    history_size: 1,
    subscriber_max_buffer_size: 4,
    max_subscribers: 16,
    max_publishers: crate::radio_frame::qos::MAX_PUBLISHERS,
    max_listeners: 16,
};

crate::described_struct! {
    #[type_name("rascene::DaemonStatus")]
    /// The daemon's figures at one instant. 312 bytes, alignment 8, field order fixed.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct DaemonStatus {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// Status messages since the daemon started, from 0.
        pub sequence: u64,
        /// When the figures were taken, CLOCK_REALTIME, ns.
        pub sys_timestamp_ns: u64,
        pub frames_published: u64,
        /// Published radio frames per second over the last second.
        pub frames_per_s: f64,
        /// Frame start to publish and processing per frame over the recent frames, ms.
        pub latency_p50_ms: f64,
        pub latency_max_ms: f64,
        pub processing_p50_ms: f64,
        pub processing_max_ms: f64,
        /// Drops by cause.
        pub dropped_processing_behind: u64,
        pub lost_in_sequence: u64,
        pub publish_errors: u64,
        /// Board faults.
        pub timeouts: u64,
        pub dma_errors: u64,
        pub core_errors: u64,
        pub short_transfers: u64,
        pub missed_interrupts: u64,
        pub dma_resets: u64,
        /// Sivers die temperature, °C; NaN before the first reading.
        pub temperature_c: f64,
        /// `FLAG_*` bits.
        pub flags: u64,
        /// The payload stream (when [`FLAG_PAYLOAD`]).
        pub payload_accepted_packets: u64,
        pub payload_accepted_bytes: u64,
        pub payload_refused_packets: u64,
        pub payload_sent_packets: u64,
        pub payload_sent_bytes: u64,
        pub payload_resent_packets: u64,
        pub payload_comm_dma_faults: u64,
        /// Over every frame since the daemon started (a histogram, 0.1 % resolution), ms: frame
        /// start to publish at p99 and p99.9 and its maximum; processing at p99 and its maximum.
        pub run_latency_p99_ms: f64,
        pub run_latency_p999_ms: f64,
        pub run_latency_max_ms: f64,
        pub run_processing_p99_ms: f64,
        pub run_processing_max_ms: f64,
        /// The system clock as the kernel disciplines it (see [`FLAG_CLOCK_SYNCHRONISED`]):
        /// estimated and maximum error, and the offset still being slewed out, µs (NaN:
        /// unknown).
        pub clock_est_error_us: f64,
        pub clock_max_error_us: f64,
        pub clock_offset_us: f64,
        /// `CLOCK_SOURCE_*` bits of the time daemons seen running.
        pub clock_sources: u64,
        /// The board-to-system clock mapping: RMS of the readings about its fitted line, µs;
        /// the board clock's rate against the system clock, ppm; system clock steps detected.
        pub board_clock_jitter_us: f64,
        pub board_clock_drift_ppm: f64,
        pub board_clock_steps: u64,
    }
}

impl Default for DaemonStatus {
    fn default() -> Self {
        DaemonStatus {
            magic: MAGIC,
            version: VERSION,
            sequence: 0,
            sys_timestamp_ns: 0,
            frames_published: 0,
            frames_per_s: 0.0,
            latency_p50_ms: 0.0,
            latency_max_ms: 0.0,
            processing_p50_ms: 0.0,
            processing_max_ms: 0.0,
            dropped_processing_behind: 0,
            lost_in_sequence: 0,
            publish_errors: 0,
            timeouts: 0,
            dma_errors: 0,
            core_errors: 0,
            short_transfers: 0,
            missed_interrupts: 0,
            dma_resets: 0,
            temperature_c: f64::NAN,
            flags: 0,
            payload_accepted_packets: 0,
            payload_accepted_bytes: 0,
            payload_refused_packets: 0,
            payload_sent_packets: 0,
            payload_sent_bytes: 0,
            payload_resent_packets: 0,
            payload_comm_dma_faults: 0,
            run_latency_p99_ms: 0.0,
            run_latency_p999_ms: 0.0,
            run_latency_max_ms: 0.0,
            run_processing_p99_ms: 0.0,
            run_processing_max_ms: 0.0,
            clock_est_error_us: f64::NAN,
            clock_max_error_us: f64::NAN,
            clock_offset_us: f64::NAN,
            clock_sources: 0,
            board_clock_jitter_us: 0.0,
            board_clock_drift_ppm: 0.0,
            board_clock_steps: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn layout_is_pinned() {
        assert_eq!((size_of::<DaemonStatus>(), align_of::<DaemonStatus>()), (312, 8));
        assert_eq!(offset_of!(DaemonStatus, sequence), 8);
        assert_eq!(offset_of!(DaemonStatus, frames_per_s), 32);
        assert_eq!(offset_of!(DaemonStatus, dropped_processing_behind), 72);
        assert_eq!(offset_of!(DaemonStatus, dma_resets), 136);
        assert_eq!(offset_of!(DaemonStatus, temperature_c), 144);
        assert_eq!(offset_of!(DaemonStatus, flags), 152);
        assert_eq!(offset_of!(DaemonStatus, payload_accepted_packets), 160);
        assert_eq!(offset_of!(DaemonStatus, payload_comm_dma_faults), 208);
        assert_eq!(offset_of!(DaemonStatus, run_latency_p99_ms), 216);
        assert_eq!(offset_of!(DaemonStatus, run_processing_max_ms), 248);
        assert_eq!(offset_of!(DaemonStatus, clock_est_error_us), 256);
        assert_eq!(offset_of!(DaemonStatus, clock_sources), 280);
        assert_eq!(offset_of!(DaemonStatus, board_clock_steps), 304);
    }
}
