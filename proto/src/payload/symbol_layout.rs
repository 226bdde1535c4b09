//! Symbol layout: pilots and data subcarriers.

use super::*;

/// Where the pilots and data sit on the valid subcarriers of a numerology.
///
/// Pilots are the subcarriers at offsets k with |k| = 8, 24, 40, ... (PILOT_SPACING / 2 +
/// PILOT_SPACING m) up to V/2: symmetric about DC and exactly PILOT_SPACING apart in
/// frequency everywhere, across DC too (the delay slope estimate relies on it). Pilot j
/// (ascending frequency) is +1 if bit j of the PRBS23 sequence from [`PILOT_SEED`] is 0, else
/// -1; the pilots are the same in every symbol. The data subcarriers are the other valid
/// subcarriers, ascending frequency.
#[derive(Debug, Clone)]
pub struct SymbolLayout {
    pub(super) valid: usize,
    pub(super) fft_size: usize,
    pub(super) pilot_index: Vec<usize>,
    pub(super) pilot_offset: Vec<i32>,
    pub(super) pilot_value: Vec<f32>,
    /// Valid-subcarrier index of each data subcarrier.
    pub(super) data_index: Vec<usize>,
    /// The pilot at or below each data subcarrier (clamped to 0..pilots-2) and its linear
    /// interpolation weight towards the next pilot (clamped to 0..1: constant outside).
    pub(super) data_left_pilot: Vec<usize>,
    pub(super) data_weight: Vec<f32>,
    /// k minus the offset of that pilot, and its range over the data subcarriers.
    pub(super) data_rel: Vec<i32>,
    pub(super) rel_min: i32,
    pub(super) rel_max: i32,
}

impl SymbolLayout {
    /// The layout of `numerology` (only its `valid_subcarriers` and `fft_size` matter).
    pub fn new(numerology: &OfdmNumerology) -> Result<Self, ConfigError> {
        let valid = numerology.valid_subcarriers;
        if !valid.is_multiple_of(4) || valid < 2 * PILOT_SPACING || valid > numerology.fft_size.saturating_sub(2) {
            return Err(ConfigError::out_of_range(
                "numerology.valid_subcarriers",
                valid,
                format!(
                    "a multiple of 4 from {} (two pilots) to {} (fft_size - 2) for the payload",
                    2 * PILOT_SPACING,
                    numerology.fft_size.saturating_sub(2)
                ),
            ));
        }
        let mut pilot_index = Vec::new();
        let mut pilot_offset = Vec::new();
        let mut data_index = Vec::new();
        let mut data_offset = Vec::new();
        for i in 0..valid {
            let k = numerology.subcarrier_offset(i) as i32;
            if k.unsigned_abs() as usize % PILOT_SPACING == PILOT_SPACING / 2 {
                pilot_index.push(i);
                pilot_offset.push(k);
            } else {
                data_index.push(i);
                data_offset.push(k);
            }
        }
        let mut prbs = Prbs23::new(PILOT_SEED);
        let mut byte = 0u8;
        let pilot_value = (0..pilot_index.len())
            .map(|j| {
                if j % 8 == 0 {
                    byte = prbs.next_byte();
                }
                if (byte >> (7 - j % 8)) & 1 == 0 {
                    1.0
                } else {
                    -1.0
                }
            })
            .collect();
        let pilots = pilot_offset.len();
        let (mut data_left_pilot, mut data_weight, mut data_rel) = (Vec::new(), Vec::new(), Vec::new());
        for &k in &data_offset {
            let left = pilot_offset.iter().rposition(|&p| p <= k).unwrap_or(0).min(pilots - 2);
            let rel = k - pilot_offset[left];
            data_left_pilot.push(left);
            data_weight.push((rel as f32 / PILOT_SPACING as f32).clamp(0.0, 1.0));
            data_rel.push(rel);
        }
        let rel_min = data_rel.iter().copied().min().unwrap_or(0);
        let rel_max = data_rel.iter().copied().max().unwrap_or(0);
        Ok(SymbolLayout {
            valid,
            fft_size: numerology.fft_size,
            pilot_index,
            pilot_offset,
            pilot_value,
            data_index,
            data_left_pilot,
            data_weight,
            data_rel,
            rel_min,
            rel_max,
        })
    }

    /// Valid subcarriers per symbol (pilots + data).
    pub fn valid_subcarriers(&self) -> usize {
        self.valid
    }

    /// Valid-subcarrier indices of the pilots, ascending.
    pub fn pilot_indices(&self) -> &[usize] {
        &self.pilot_index
    }

    /// The pilot values (+1 or -1), in the order of [`Self::pilot_indices`].
    pub fn pilot_values(&self) -> &[f32] {
        &self.pilot_value
    }

    /// Valid-subcarrier indices of the data subcarriers, ascending.
    pub fn data_indices(&self) -> &[usize] {
        &self.data_index
    }

    pub fn data_subcarriers(&self) -> usize {
        self.data_index.len()
    }

    /// Stream bytes one symbol carries: whole bytes of the data subcarriers' bits. Data
    /// subcarriers left over (only when QPSK's data count is not a multiple of 4) carry the
    /// point of bits 00, (1 + j)/sqrt(2).
    pub fn bytes_per_symbol(&self, modulation: Modulation) -> usize {
        self.data_subcarriers() * modulation.bits_per_subcarrier() / 8
    }

    /// Writes the X(k) of one symbol carrying `bytes` (exactly [`Self::bytes_per_symbol`] of
    /// them) into `out` (the valid subcarriers, ascending frequency). No allocation.
    pub fn map_symbol(&self, bytes: &[u8], modulation: Modulation, out: &mut [Complex32]) {
        assert_eq!(bytes.len(), self.bytes_per_symbol(modulation), "bytes of one payload symbol");
        assert_eq!(out.len(), self.valid, "valid subcarriers");
        let data = self.data_subcarriers();
        // Map contiguously into the front, then spread in place to the data positions from
        // the top down: data subcarrier d goes to index >= d, so nothing unread is overwritten.
        match modulation {
            Modulation::Qpsk => {
                let n = bytes.len() * 4;
                qpsk_map(bytes, &mut out[..n]);
                let a = std::f32::consts::FRAC_1_SQRT_2;
                out[n..data].fill(Complex32::new(a, a));
            }
            Modulation::Qam16 => {
                let n = bytes.len() * 2;
                qam16_map(bytes, &mut out[..n]);
                out[n..data].fill(qam16_point(0));
            }
        }
        for d in (0..data).rev() {
            out[self.data_index[d]] = out[d];
        }
        for (&i, &p) in self.pilot_index.iter().zip(&self.pilot_value) {
            out[i] = Complex32::new(p, 0.0);
        }
    }
}
