//! The contracts of the Rascene sensing device.
//!
//! Everything that two independently written pieces must agree on lives here and only here:
//! - [`numerology`]: the OFDM numerology (the seed paper's values by default) and its derived
//!   quantities (subcarrier spacing, range bin, valid subcarrier map);
//! - [`modulation`]: how payload bytes become the QPSK symbols X(k) on the valid subcarriers,
//!   and the fill pattern sent when no payload is waiting;
//! - [`payload`]: the communication payload's PHY (packets, scrambler, pilots, QPSK/16-QAM
//!   mapping) and its reference receiver, shared by the daemon and hwsim's peer (see
//!   `PAYLOAD.md`);
//! - [`schedule`]: which Tx/Rx beam each OFDM symbol of a sensing frame uses;
//! - [`geometry`]: the antenna element positions, as data;
//! - [`regmap`]: the FPGA register map (the contract with the bitstream, see `REGISTER_MAP.md`)
//!   and the Sivers transceiver's SPI framing;
//! - [`calibration`]: the calibration file `rascened calibrate` writes (see `CALIBRATION.md`);
//! - [`radio_frame`], [`voxel_grid`], [`points`], [`window`], [`scene`], [`cir`], [`raw`], [`status`]: the
//!   shared-memory messages the daemon publishes, and [`pose`]: the stamped sensor pose it reads
//!   (see `MESSAGES.md`); [`layout`]: their field tables, the schemas of recordings
//!   (`RECORDING.md`).
//!
//! The simulator (`rascene-hwsim`) implements these contracts; the driver and daemon use them.
//! Neither sees the other's code.

pub mod calibration;
pub mod cir;
pub mod error;
pub mod files;
pub mod geometry;
pub mod ground_truth;
#[cfg(feature = "ipc")]
pub mod ipc;
pub mod layout;
pub mod modulation;
pub mod numerology;
pub mod payload;
pub mod points;
pub mod pose;
pub mod radio_frame;
pub mod raw;
pub mod regmap;
pub mod scene;
pub mod schedule;
pub mod status;
pub mod voxel_grid;
pub mod window;

pub use error::ConfigError;

/// Speed of light in vacuum, m/s (exact, SI).
pub const SPEED_OF_LIGHT_M_S: f64 = 299_792_458.0;

/// Boltzmann constant, J/K (exact, SI).
pub const BOLTZMANN_J_PER_K: f64 = 1.380_649e-23;

/// Reference temperature for thermal noise, K (IEEE standard noise temperature).
pub const NOISE_REFERENCE_TEMPERATURE_K: f64 = 290.0;

/// The complex sample type used for baseband IQ and channel values.
pub type Complex32 = num_complex::Complex<f32>;
pub type Complex64 = num_complex::Complex<f64>;
