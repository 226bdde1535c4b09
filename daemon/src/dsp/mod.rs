//! The per-frame signal processing: CIR extraction and beamforming.
//!
//! Everything here is allocation-free per frame: plans, tables and scratch are built once.

pub mod beamformer;
pub mod cir;
pub mod grid;
pub mod link_budget;
pub mod point_spread;
pub mod tx;
pub mod window;
