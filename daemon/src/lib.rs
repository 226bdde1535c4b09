//! `rascened`: the Rascene real-time sensing daemon, as a library so that tests and tools can
//! run it in-process. The binary is `src/main.rs`.

pub mod args;
pub mod board;
pub mod bringup;
pub mod calibration;
pub mod config;
pub mod control;
pub mod daemon;
pub mod error;
pub mod local_socket;
pub mod metrics;
pub mod outputs;
pub mod payload;
pub mod pose;
pub mod publisher;
pub mod realtime;
pub mod regulatory;
pub mod stats;
pub mod system_clock;
pub mod version;
