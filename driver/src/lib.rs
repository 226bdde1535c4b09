//! The Rascene board driver.
//!
//! [`Board`] drives the sensing core, the AXI DMA and the Sivers beam tables described in
//! `proto/REGISTER_MAP.md` through the small traits of [`backend`], so that the Linux
//! backends on the device and the simulator in tests plug in without touching the daemon.

pub mod backend;
pub mod board;
pub mod clock;
pub mod comm;
pub mod error;
/// The device's backends: UIO, u-dma-buf and spidev.
#[cfg(target_os = "linux")]
pub mod linux;
pub mod sivers;

pub use backend::{BoardParts, DmaBuffer, Interrupt, RegisterBlock, SpiBus};
pub use board::{Board, BoardConfig, BoardIdentity, DriverCounters, Frame, FrameFault, FrameInfo};
pub use clock::{BoardClockMap, ClockMapSummary, ClockReading};
pub use comm::{CommCounters, CommParts, CommPoll, CommTx};
pub use error::DriverError;
pub use sivers::{BeamTable, Sivers};
