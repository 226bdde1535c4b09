//! The per-pair channel impulse responses published per sensing frame when
//! `[outputs.cir] enabled` (documented in `proto/MESSAGES.md`), for research consumers.
//!
//! iceoryx2 publish-subscribe service `<prefix>/cir`: payload `[f32]`, the complex CIR of every
//! Tx/Rx pair over the radio frame's range bins as interleaved (re, im), user header
//! [`CirHeader`]; an event service of the same name is notified once per frame. Same QoS as
//! the radio frame ([`crate::radio_frame::qos`]).
//!
//! Each CIR is the one the beamformer sums: H = Y / X with the exact X sent, calibrated (when
//! header bit 1 is set), range-windowed, DC filled, IFFT (zero-padded when the grid asks),
//! divided by the number of valid subcarriers; for the Hadamard schedule after decoding.
//! Beamforming them by the seed paper's Eq. (3) with the array geometry gives the radio frame.

use crate::radio_frame::FrameStamp;
// The derive names the trait unqualified.
#[cfg(feature = "ipc")]
use iceoryx2::prelude::ZeroCopySend;

/// "RASI".
pub const MAGIC: u32 = 0x5241_5349;
pub const VERSION: u32 = 1;

/// Service name suffix; the full name is `<prefix>/cir`.
pub const CIR_SERVICE: &str = "cir";

crate::described_struct! {
    #[type_name("rascene::CirHeader")]
    /// The header of every CIR sample. 128 bytes, alignment 8, field order fixed. Bytes 8..96
    /// (sequence to orientation) are the radio frame's, at the same offsets.
    #[repr(C)]
    #[derive(Debug, Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct CirHeader {
        /// [`MAGIC`].
        pub magic: u32,
        /// [`VERSION`].
        pub version: u32,
        /// The radio frame's stamp (sequence, timestamps, flags, pose), copied from its header.
        pub stamp: FrameStamp,
        /// [pairs, n_range]: pair p = tx * 16 + rx; complex value (p, r) at payload
        /// [2 (p n_range + r)] (re) and [2 (p n_range + r) + 1] (im).
        pub dims: [u32; 2],
        /// pairs * n_range complex values (the payload holds twice as many f32).
        pub number_of_elements: u32,
        /// Centre of range bin r: range_start_m + r * range_step_m (the radio frame's range axis).
        pub range_start_m: f32,
        pub range_step_m: f32,
        /// 0: one-hot (each pair measured in its own symbol), 1: Hadamard-coded and decoded.
        pub schedule: u32,
        /// Valid subcarriers V the CIR is normalised by.
        pub valid_subcarriers: u32,
        pub reserved: u32,
    }
}

impl Default for CirHeader {
    fn default() -> Self {
        CirHeader {
            magic: MAGIC,
            version: VERSION,
            stamp: FrameStamp::default(),
            dims: [0; 2],
            number_of_elements: 0,
            range_start_m: 0.0,
            range_step_m: 0.0,
            schedule: 0,
            valid_subcarriers: 0,
            reserved: 0,
        }
    }
}

impl CirHeader {
    /// Index of the real part of pair `pair`'s range bin `r` in the payload.
    pub fn index(&self, pair: usize, r: usize) -> usize {
        2 * (pair * self.dims[1] as usize + r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn header_layout_is_pinned() {
        assert_eq!(size_of::<CirHeader>(), 128);
        assert_eq!(align_of::<CirHeader>(), 8);
        let offsets = [
            (offset_of!(CirHeader, stamp), 8),
            (offset_of!(CirHeader, magic), 0),
            (offset_of!(CirHeader, version), 4),
            (offset_of!(CirHeader, dims), 96),
            (offset_of!(CirHeader, number_of_elements), 104),
            (offset_of!(CirHeader, range_start_m), 108),
            (offset_of!(CirHeader, range_step_m), 112),
            (offset_of!(CirHeader, schedule), 116),
            (offset_of!(CirHeader, valid_subcarriers), 120),
            (offset_of!(CirHeader, reserved), 124),
        ];
        for (i, (got, want)) in offsets.iter().enumerate() {
            assert_eq!(got, want, "field {i}");
        }
    }

    #[cfg(feature = "ipc")]
    #[test]
    fn type_name_is_the_cross_language_one() {
        // SAFETY: type_name only returns the static string given to the derive.
        let name = unsafe { <CirHeader as iceoryx2::prelude::ZeroCopySend>::type_name() };
        assert_eq!(name, "rascene::CirHeader");
    }

    #[test]
    fn index_interleaves_pairs_then_bins() {
        let h = CirHeader { dims: [256, 82], ..Default::default() };
        assert_eq!(h.index(0, 0), 0);
        assert_eq!(h.index(0, 1), 2);
        assert_eq!(h.index(3, 5), 2 * (3 * 82 + 5));
    }
}
