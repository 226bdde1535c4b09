//! `rascene-hwsim`: the stand-in for the RFSoC board and the Sivers 60 GHz phased array.
//!
//! It implements the register map of `proto/REGISTER_MAP.md` (sensing core, AXI DMA in direct
//! register mode, the Sivers SPI register file, the UIO interrupt) and synthesises every frame's
//! Rx burst from the Tx burst through physics faithful enough to test the DSP for real:
//! exact per-element path delays applied per subcarrier, the bistatic radar equation for point
//! targets, image-method specular planes, Tx->Rx leakage, thermal noise and a clipping int16 ADC.
//!
//! - [`scene`]: what the radar looks at (TOML scene files);
//! - [`rf`]: radio parameters (power, gains, noise, leakage, ADC scale);
//! - [`impairments`], [`phase_noise`]: the hardware impairments calibration must remove (element
//!   errors, timing offset, weight codes, IQ imbalance, DC offsets, LO phase noise, ADC resolution,
//!   oxygen absorption, die warm-up);
//! - [`materials`]: 60 GHz building materials (P.2040 permittivities, slab reflection/transmission);
//! - [`propagation`]: the paths a scene offers (scatterers, surfaces, ghosts, clutter, occlusion);
//! - [`channel`]: the frequency response of every element pair for a scene;
//! - [`motion`], [`ground_truth`]: sensor trajectories, per-frame pose and depth-map ground truth;
//! - [`board`]: the in-process simulated board ([`SimBoard`]), with the communication stream of
//!   register map 1.1;
//! - [`peer`]: the remote receiver of the payload, on the communication stream and in the
//!   sensing bursts (free-space link per beam, proto's reference payload receiver per lane, the
//!   per-stream reorder stage, packet records, [`PeerStats`]);
//! - [`serve`]: the board in its own process behind emulated UIO, u-dma-buf and spidev (`hwsim serve`).
//!
//! It depends on `rascene-proto` only. Everything is deterministic for a given seed.

pub mod board;
pub mod channel;
pub mod dataset;
mod dma_memory;
pub mod faults;
pub mod ground_truth;
pub mod impairments;
pub mod materials;
pub mod motion;
pub mod peer;
pub mod phase_noise;
pub mod propagation;
pub mod rf;
pub mod scene;
pub mod serve;
mod sivers;
mod synth;
pub mod world;

pub use board::{Device, Pacing, SimBoard, SimConfig, SimError};
pub use channel::PairChannels;
pub use dma_memory::DmaRegion;
pub use faults::{DmaError, Fault};
pub use ground_truth::{DepthMap, FieldOfView, GroundTruth};
pub use impairments::{ImpairmentPreset, Impairments};
pub use materials::Material;
pub use motion::{Pose, Trajectory};
pub use peer::{PeerConfig, PeerStats};
pub use rf::RfParams;
pub use scene::{Plane, PointTarget, Scene, SceneError};
