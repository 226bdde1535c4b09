//! Rascene datasets and the seed's metrics (`proto/RECORDING.md`, "Datasets").
//!
//! - [`build`]: each environment of a collection (`hwsim dataset`) recorded from the daemon on
//!   its simulated board, with the ground truth of every keyframe window.
//! - [`truth`]: the ground truth of a keyframe, from the simulated scene or from LiDAR points.
//! - [`lidar`]: the truth of a real recording from a LiDAR recorded beside it.
//! - [`evaluate`]: the fused scene against its truth with 1 to 5 frames and perturbed poses.
//! - [`metrics`]: AbsRel, MAE, RMSE, the Chamfer distance.

use std::path::PathBuf;

pub mod build;
pub mod evaluate;
pub mod lidar;
pub mod metrics;
pub mod truth;

/// The `#[repr(C)]` header at the start of a native message (`proto/RECORDING.md`), if the
/// message is long enough to hold one.
pub(crate) fn native_header<H: bytemuck::Pod>(data: &[u8]) -> Option<H> {
    let size = std::mem::size_of::<H>();
    (data.len() >= size).then(|| bytemuck::pod_read_unaligned(&data[..size]))
}

/// The little-endian `f32` values of a native message's payload.
pub(crate) fn f32_values(payload: &[u8]) -> Vec<f32> {
    payload.chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{0}")]
    Invalid(String),
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error(transparent)]
    Recording(#[from] rascene_cli::recording::RecordingError),
    #[error(transparent)]
    Config(#[from] rascene_proto::ConfigError),
    #[error(transparent)]
    Daemon(#[from] rascened::error::DaemonError),
}
