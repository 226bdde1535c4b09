//! Rascene's signal processing: one frame from Rx burst to radio-frame cells (CIR extraction,
//! then beamforming), what predicts and describes it (the grid, the range window, the point
//! spread, the link budget), what is derived from the cells (the voxel grid, the point
//! detections, the keyframe window), and the fusion of a keyframe window into one scene (the
//! seed's warping and fusion, with occupancy and depth heads).
//!
//! A library with no I/O: it depends on `rascene-proto` and numeric crates only (no iceoryx2, no
//! simulator, no driver, no async runtime), so the daemon, replay and reprocessing, the
//! benchmarks and any offline consumer run the very same arithmetic. Its inputs are resolved
//! types (numerology, schedule, geometry, window, grid), not the daemon's configuration.
//!
//! Everything here is allocation-free per frame: plans, tables and scratch are built once.

pub mod beamformer;
pub mod calibration;
pub mod cir;
pub mod fusion;
pub mod grid;
pub mod keyframe_window;
pub mod link_budget;
pub mod pipeline;
pub mod point_spread;
pub mod points;
pub mod tx;
pub mod voxel_grid;
pub mod window;
