//! The regulatory guard (`[regulatory]`): the daemon refuses a configuration that would
//! transmit outside the licence-exempt 60 GHz band or above its EIRP limit, before any
//! hardware is touched (also `rascened --check-config`).
//!
//! EIRP of the worst case the configuration can produce: all 16 Tx elements driven at their
//! rated power and adding in phase (the communication beam, or a Hadamard code row in its
//! direction): total conducted power + element gain + 10 log10(16) of array gain. One-hot
//! sensing symbols stay 24 dB below that, but the guard does not count on the schedule.

use rascene_proto::error::check_range;
use rascene_proto::geometry::ELEMENTS_PER_ARRAY;
use rascene_proto::numerology::OfdmNumerology;
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

/// `[regulatory]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegulatoryConfig {
    /// The band the whole occupied spectrum must stay inside, Hz: [low, high]. Default the
    /// 57-71 GHz of FCC 15.255 and ETSI EN 305 550; narrower regions (e.g. 57-66 GHz) set it.
    pub band_hz: [f64; 2],
    /// Largest EIRP allowed, dBm (mean EIRP; 40 dBm under FCC 15.255 and ETSI EN 305 550).
    pub max_eirp_dbm: f64,
    /// The radio's total conducted Tx power over the 16 elements at the rated level, dBm (the
    /// front end's setting on the device; `--sim` checks `[sim.rf] tx_power_dbm` instead).
    pub tx_power_dbm: f64,
    /// Boresight gain of one element, dBi (`--sim`: `[sim.rf] element_gain_dbi`).
    pub element_gain_dbi: f64,
}

impl Default for RegulatoryConfig {
    fn default() -> Self {
        RegulatoryConfig { band_hz: [57.0e9, 71.0e9], max_eirp_dbm: 40.0, tx_power_dbm: 20.0, element_gain_dbi: 5.0 }
    }
}

/// The regulated band's limits: what no configuration may exceed.
const BAND_LIMITS_HZ: (f64, f64) = (57.0e9, 71.0e9);
/// The highest EIRP any 60 GHz rule allows (FCC 15.255 peak), dBm.
const EIRP_CEILING_DBM: f64 = 43.0;

impl RegulatoryConfig {
    /// Checks the keys, then the carrier against the band and the worst-case EIRP of a radio
    /// of `tx_power_dbm` and `element_gain_dbi` against the limit.
    pub fn check(
        &self,
        numerology: &OfdmNumerology,
        tx_power_dbm: f64,
        element_gain_dbi: f64,
    ) -> Result<(), ConfigError> {
        let [low, high] = self.band_hz;
        check_range("regulatory.band_hz[0]", low, BAND_LIMITS_HZ.0, BAND_LIMITS_HZ.1, "Hz")?;
        check_range("regulatory.band_hz[1]", high, low, BAND_LIMITS_HZ.1, "Hz (and above band_hz[0])")?;
        check_range("regulatory.max_eirp_dbm", self.max_eirp_dbm, -30.0, EIRP_CEILING_DBM, "dBm")?;
        check_range("regulatory.tx_power_dbm", self.tx_power_dbm, -30.0, 40.0, "dBm")?;
        check_range("regulatory.element_gain_dbi", self.element_gain_dbi, -10.0, 20.0, "dBi")?;
        let half = numerology.occupied_bandwidth_hz() / 2.0;
        let (lowest, highest) = (numerology.carrier_hz - half, numerology.carrier_hz + half);
        if lowest < low || highest > high {
            return Err(ConfigError::out_of_range(
                "numerology.carrier_hz",
                format!("{:.4} GHz (occupying {:.4} to {:.4} GHz)", numerology.carrier_hz / 1e9, lowest / 1e9, highest / 1e9),
                format!(
                    "{:.4} to {:.4} GHz: the {:.3} GHz occupied must stay inside regulatory.band_hz, {:.1} to {:.1} GHz",
                    (low + half) / 1e9,
                    (high - half) / 1e9,
                    2.0 * half / 1e9,
                    low / 1e9,
                    high / 1e9
                ),
            ));
        }
        let eirp = worst_case_eirp_dbm(tx_power_dbm, element_gain_dbi);
        if eirp > self.max_eirp_dbm {
            return Err(ConfigError::out_of_range(
                "regulatory.max_eirp_dbm",
                format!(
                    "{eirp:.1} dBm of EIRP ({tx_power_dbm:.1} dBm conducted + {element_gain_dbi:.1} dBi + {:.1} dB of array gain)",
                    array_gain_db()
                ),
                format!("at most {:.1} dBm: lower the Tx power", self.max_eirp_dbm),
            ));
        }
        Ok(())
    }
}

/// 10 log10(16): the gain of 16 elements adding in phase.
fn array_gain_db() -> f64 {
    10.0 * (ELEMENTS_PER_ARRAY as f64).log10()
}

/// EIRP of the 16 elements at `tx_power_dbm` in total, each of `element_gain_dbi`, in phase.
pub fn worst_case_eirp_dbm(tx_power_dbm: f64, element_gain_dbi: f64) -> f64 {
    tx_power_dbm + element_gain_dbi + array_gain_db()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_radio_is_within_the_limit_with_3_db_to_spare() {
        let n = OfdmNumerology::default();
        let r = RegulatoryConfig::default();
        assert!((worst_case_eirp_dbm(20.0, 5.0) - 37.04).abs() < 0.01);
        r.check(&n, r.tx_power_dbm, r.element_gain_dbi).unwrap();
    }

    #[test]
    fn a_carrier_whose_band_leaves_57_to_71_ghz_is_refused_naming_the_key_and_range() {
        let r = RegulatoryConfig::default();
        for carrier in [56.0e9, 57.5e9, 70.6e9, 72.0e9] {
            let n = OfdmNumerology { carrier_hz: carrier, ..Default::default() };
            let e = r.check(&n, 20.0, 5.0).unwrap_err().to_string();
            assert!(e.contains("numerology.carrier_hz") && e.contains("57.5400 to 70.4600 GHz"), "{carrier}: {e}");
        }
        for carrier in [57.54e9, 64.0e9, 70.46e9] {
            let n = OfdmNumerology { carrier_hz: carrier, ..Default::default() };
            r.check(&n, 20.0, 5.0).unwrap();
        }
        // A narrower region's band.
        let japan = RegulatoryConfig { band_hz: [57.0e9, 66.0e9], ..Default::default() };
        let n = OfdmNumerology { carrier_hz: 66.0e9, ..Default::default() };
        assert!(japan.check(&n, 20.0, 5.0).unwrap_err().to_string().contains("57.5400 to 65.4600 GHz"));
    }

    #[test]
    fn an_eirp_above_the_limit_is_refused_with_the_figures() {
        let n = OfdmNumerology::default();
        let r = RegulatoryConfig::default();
        // 24 + 5 + 12.04 = 41.04 dBm > 40.
        let e = r.check(&n, 24.0, 5.0).unwrap_err().to_string();
        assert!(e.contains("regulatory.max_eirp_dbm") && e.contains("41.0 dBm") && e.contains("at most 40.0"), "{e}");
        r.check(&n, 22.9, 5.0).unwrap();
        let e = RegulatoryConfig { max_eirp_dbm: 50.0, ..Default::default() }.check(&n, 20.0, 5.0).unwrap_err();
        assert!(e.to_string().contains("regulatory.max_eirp_dbm") && e.to_string().contains("43"), "{e}");
        let e = RegulatoryConfig { band_hz: [50.0e9, 71.0e9], ..Default::default() }.check(&n, 20.0, 5.0).unwrap_err();
        assert!(e.to_string().contains("regulatory.band_hz[0]"), "{e}");
    }
}
