//! The daemon's error: what stopped it from starting or from sensing.

use rascene_driver::DriverError;
use thiserror::Error;

use crate::payload::IngestError;
use rascene_proto::ipc::PublishError;

#[derive(Debug, Error)]
pub enum DaemonError {
    #[error("configuration: {0}")]
    Config(#[from] rascene_proto::ConfigError),
    #[error("board: {0}")]
    Driver(#[from] DriverError),
    #[error("publishing: {0}")]
    Publish(#[from] PublishError),
    #[error("simulated board: {0}")]
    Sim(String),
    #[error("board interfaces: {0}")]
    Hardware(String),
    #[error("{consecutive} consecutive frames failed, last: {last}")]
    TooManyFaults { consecutive: u32, last: String },
    #[error("calibration: {0}")]
    Calibration(String),
    #[error("calibration refused, no file written: {0}")]
    CalibrationRefused(#[from] rascene_dsp::calibration::CalibrationRefusal),
    #[error("{0}")]
    CalibrationFile(#[from] rascene_proto::calibration::CalibrationLoadError),
    #[error("the {0} thread ended unexpectedly")]
    ThreadDied(&'static str),
    #[error("payload ingest: {0}")]
    Ingest(#[from] IngestError),
    #[error("payload stream: {0}")]
    Payload(String),
}
