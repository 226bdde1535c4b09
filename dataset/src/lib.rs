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
