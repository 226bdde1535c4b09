//! OFDM numerology of the sensing waveform.
//!
//! Subcarrier convention: the `valid_subcarriers` occupied subcarriers sit symmetrically
//! around DC, which is left empty (a null at DC keeps the LO leakage and DC offset of the
//! direct-conversion radio out of the data): offsets k = -V/2 ..= -1 and 1 ..= V/2, in units of
//! the subcarrier spacing. Valid subcarrier number i (0-based, ascending frequency) has offset
//! `subcarrier_offset(i)` and lives in FFT bin `fft_bin(i)` = k mod N.

use serde::{Deserialize, Serialize};

use crate::error::{check_range, ConfigError};
use crate::SPEED_OF_LIGHT_M_S;

/// The OFDM numerology. Defaults are the seed paper's (supplementary table).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OfdmNumerology {
    /// RF carrier frequency, Hz.
    pub carrier_hz: f64,
    /// Complex baseband sample rate of the DAC/ADC streams, samples/s.
    pub sample_rate_hz: f64,
    /// FFT size N.
    pub fft_size: usize,
    /// Number of occupied subcarriers V (even, DC excluded).
    pub valid_subcarriers: usize,
    /// Cyclic prefix length, samples.
    pub cyclic_prefix: usize,
    /// OFDM symbols per sensing frame (one per Tx/Rx pair for the one-hot schedule).
    pub symbols_per_frame: usize,
    /// Sensing frames per second.
    pub frame_rate_hz: f64,
}

impl Default for OfdmNumerology {
    fn default() -> Self {
        OfdmNumerology {
            carrier_hz: 60.0e9,
            sample_rate_hz: 1.2288e9,
            fft_size: 1024,
            valid_subcarriers: 900,
            cyclic_prefix: 276,
            symbols_per_frame: 256,
            frame_rate_hz: 10.0,
        }
    }
}

/// Largest number of symbols one sensing frame may have: the FPGA's beam sequencer table length.
pub const MAX_SYMBOLS_PER_FRAME: usize = crate::regmap::core::SEQUENCER_TABLE_ENTRIES;

impl OfdmNumerology {
    /// Checks every field against the range the bitstream and the processing support.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_range("numerology.carrier_hz", self.carrier_hz, 1.0e9, 100.0e9, "Hz")?;
        check_range("numerology.sample_rate_hz", self.sample_rate_hz, 1.0e6, 5.0e9, "samples/s")?;
        check_range("numerology.fft_size", self.fft_size, 64, 8192, "")?;
        if !self.fft_size.is_power_of_two() {
            return Err(ConfigError::out_of_range(
                "numerology.fft_size",
                self.fft_size,
                "a power of two from 64 to 8192",
            ));
        }
        let max_valid = self.fft_size - 2;
        if !self.valid_subcarriers.is_multiple_of(4) || self.valid_subcarriers < 4 || self.valid_subcarriers > max_valid
        {
            return Err(ConfigError::out_of_range(
                "numerology.valid_subcarriers",
                self.valid_subcarriers,
                format!("a multiple of 4 from 4 to {max_valid} (fft_size - 2)"),
            ));
        }
        // The cyclic prefix is the echo delay a symbol absorbs: the unambiguous range.
        check_range(
            "numerology.cyclic_prefix",
            self.cyclic_prefix,
            1,
            self.fft_size - 1,
            "samples (it sets the unambiguous range, grid.range_max_m's bound)",
        )?;
        check_range("numerology.symbols_per_frame", self.symbols_per_frame, 1, MAX_SYMBOLS_PER_FRAME, "symbols")?;
        check_range("numerology.frame_rate_hz", self.frame_rate_hz, 0.1, 1000.0, "Hz")?;
        let burst_s = self.sensing_burst_duration_s();
        let period_s = 1.0 / self.frame_rate_hz;
        if burst_s >= period_s {
            return Err(ConfigError::invalid(
                "numerology.frame_rate_hz",
                format!(
                    "a frame of {} symbols lasts {:.1} us, longer than the frame period {:.1} us; \
                     accepted: frame_rate_hz below {:.1}",
                    self.symbols_per_frame,
                    burst_s * 1e6,
                    period_s * 1e6,
                    1.0 / burst_s
                ),
            ));
        }
        let ticks = self.frame_period_ticks();
        if ticks > u32::MAX as u64 {
            return Err(ConfigError::invalid(
                "numerology.frame_rate_hz",
                format!("the frame period of {ticks} sample clocks does not fit the 32-bit FRAME_PERIOD register"),
            ));
        }
        Ok(())
    }

    pub fn subcarrier_spacing_hz(&self) -> f64 {
        self.sample_rate_hz / self.fft_size as f64
    }

    /// Samples of one OFDM symbol including its cyclic prefix.
    pub fn symbol_len(&self) -> usize {
        self.fft_size + self.cyclic_prefix
    }

    pub fn symbol_duration_s(&self) -> f64 {
        self.symbol_len() as f64 / self.sample_rate_hz
    }

    /// Samples of one sensing frame's burst (all its symbols, CPs included).
    pub fn frame_samples(&self) -> usize {
        self.symbol_len() * self.symbols_per_frame
    }

    pub fn sensing_burst_duration_s(&self) -> f64 {
        self.frame_samples() as f64 / self.sample_rate_hz
    }

    /// The frame period in sample clocks, as programmed into the FRAME_PERIOD register.
    pub fn frame_period_ticks(&self) -> u64 {
        (self.sample_rate_hz / self.frame_rate_hz).round() as u64
    }

    pub fn occupied_bandwidth_hz(&self) -> f64 {
        self.valid_subcarriers as f64 * self.subcarrier_spacing_hz()
    }

    pub fn wavelength_m(&self) -> f64 {
        SPEED_OF_LIGHT_M_S / self.carrier_hz
    }

    /// Range covered by one sample of two-way delay, c / (2 fs): the bin width of an
    /// N-point IFFT of the channel.
    pub fn range_bin_m(&self) -> f64 {
        SPEED_OF_LIGHT_M_S / (2.0 * self.sample_rate_hz)
    }

    /// Two-way range resolution of the occupied band, c / (2 B).
    pub fn range_resolution_m(&self) -> f64 {
        SPEED_OF_LIGHT_M_S / (2.0 * self.occupied_bandwidth_hz())
    }

    /// Largest range whose echo still ends inside the cyclic prefix (free of inter-symbol interference).
    pub fn max_unambiguous_range_m(&self) -> f64 {
        self.cyclic_prefix as f64 * self.range_bin_m()
    }

    /// Subcarrier offset (in subcarrier spacings) of valid subcarrier `i`, ascending frequency.
    pub fn subcarrier_offset(&self, i: usize) -> i64 {
        let half = (self.valid_subcarriers / 2) as i64;
        let i = i as i64;
        if i < half {
            i - half
        } else {
            i - half + 1
        }
    }

    /// FFT bin holding valid subcarrier `i`.
    pub fn fft_bin(&self, i: usize) -> usize {
        self.subcarrier_offset(i).rem_euclid(self.fft_size as i64) as usize
    }

    /// FFT bins of all valid subcarriers, ascending frequency.
    pub fn valid_bins(&self) -> Vec<usize> {
        (0..self.valid_subcarriers).map(|i| self.fft_bin(i)).collect()
    }

    /// Baseband frequency of valid subcarrier `i`, Hz.
    pub fn subcarrier_baseband_hz(&self, i: usize) -> f64 {
        self.subcarrier_offset(i) as f64 * self.subcarrier_spacing_hz()
    }

    /// Payload bytes one QPSK symbol carries on the valid subcarriers.
    pub fn qpsk_bytes_per_symbol(&self) -> usize {
        self.valid_subcarriers * 2 / 8
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_numerology_derived_values() {
        let n = OfdmNumerology::default();
        n.validate().unwrap();
        assert!((n.subcarrier_spacing_hz() - 1.2e6).abs() < 1e-3);
        assert!((n.occupied_bandwidth_hz() - 1.08e9).abs() < 1.0);
        assert!((n.range_bin_m() - 0.12198).abs() < 1e-4);
        assert!((n.symbol_duration_s() * 1e6 - 1.0579).abs() < 1e-3);
        assert!((n.max_unambiguous_range_m() - 33.67).abs() < 0.01);
        assert_eq!(n.frame_period_ticks(), 122_880_000);
        assert_eq!(n.qpsk_bytes_per_symbol(), 225);
    }

    #[test]
    fn valid_subcarriers_skip_dc_and_are_symmetric() {
        let n = OfdmNumerology::default();
        let bins = n.valid_bins();
        assert_eq!(bins.len(), 900);
        assert_eq!(n.subcarrier_offset(0), -450);
        assert_eq!(n.subcarrier_offset(449), -1);
        assert_eq!(n.subcarrier_offset(450), 1);
        assert_eq!(n.subcarrier_offset(899), 450);
        assert_eq!(bins[0], 1024 - 450);
        assert_eq!(bins[450], 1);
        assert!(!bins.contains(&0));
        let mut sorted = bins.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 900);
    }

    #[test]
    fn rejects_out_of_range_with_key_and_range() {
        let n = OfdmNumerology { fft_size: 1000, ..Default::default() };
        let e = n.validate().unwrap_err().to_string();
        assert!(e.contains("numerology.fft_size") && e.contains("power of two"), "{e}");
        let n = OfdmNumerology { valid_subcarriers: 1023, ..Default::default() };
        let e = n.validate().unwrap_err().to_string();
        assert!(e.contains("numerology.valid_subcarriers") && e.contains("1022"), "{e}");
        let n = OfdmNumerology { frame_rate_hz: 5000.0, ..Default::default() };
        assert!(n.validate().unwrap_err().to_string().contains("numerology.frame_rate_hz"));
        let n = OfdmNumerology { carrier_hz: f64::NAN, ..Default::default() };
        assert!(n.validate().is_err());
    }
}
