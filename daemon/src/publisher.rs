//! The daemon's publishing: every output (`<prefix>/radio_frame`, `<prefix>/voxel_grid`, ...)
//! is a [`SamplePublisher`] (`rascene_proto::ipc`) created with its service's QoS and the
//! subscribers and buffers of `[publish.qos.<service>]`; the values are written straight into
//! the loaned shared-memory sample.
//!
//! iceoryx2 0.10 reserves a publisher's shared memory when it is created, for every sample the
//! QoS allows at once ([`OutputQos::reserved_samples`]): the subscribers and their buffers are
//! what a 4 GB board pays for. [`Publishing`] records each service's share for `rascene status`.

use std::collections::BTreeMap;
use std::fmt::Debug;
use std::sync::Arc;

use iceoryx2::prelude::ZeroCopySend;
use rascene_proto::error::check_range;
use rascene_proto::ipc::{PublishError, RadioFramePublisher, SamplePublisher};
use rascene_proto::radio_frame::{OutputQos, RADIO_FRAME_SERVICE};
use rascene_proto::ConfigError;
use serde::{Deserialize, Serialize};

use crate::stats::{ServiceMemory, Stats};

/// The services whose QoS `[publish.qos.<service>]` may set.
pub const CONFIGURABLE_SERVICES: [&str; 10] = [
    RADIO_FRAME_SERVICE,
    rascene_proto::voxel_grid::VOXEL_GRID_SERVICE,
    rascene_proto::points::POINTS_SERVICE,
    rascene_proto::cir::CIR_SERVICE,
    rascene_proto::window::WINDOW_SERVICE,
    rascene_proto::scene::SCENE_SERVICE,
    rascene_proto::raw::RAW_SERVICE,
    rascene_proto::raw::CALIBRATION_SERVICE,
    rascene_proto::raw::CONFIG_SERVICE,
    rascene_proto::status::STATUS_SERVICE,
];

/// `[publish.qos.<service>]`: how many subscribers the service admits and how many samples each
/// may queue; absent keys keep the service's default (`proto/MESSAGES.md`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QosConfig {
    pub max_subscribers: Option<usize>,
    pub subscriber_max_buffer_size: Option<usize>,
}

/// Checks `[publish.qos]`: known services, values in range.
pub fn validate_qos(qos: &BTreeMap<String, QosConfig>) -> Result<(), ConfigError> {
    for (service, config) in qos {
        if !CONFIGURABLE_SERVICES.contains(&service.as_str()) {
            return Err(ConfigError::invalid(
                format!("publish.qos.{service}"),
                format!("no such service; accepted: {}", CONFIGURABLE_SERVICES.join(", ")),
            ));
        }
        if let Some(n) = config.max_subscribers {
            check_range(&format!("publish.qos.{service}.max_subscribers"), n, 1, 64, "subscribers")?;
        }
        if let Some(n) = config.subscriber_max_buffer_size {
            check_range(&format!("publish.qos.{service}.subscriber_max_buffer_size"), n, 1, 64, "samples")?;
        }
    }
    Ok(())
}

/// How the daemon's publishers are created: under one prefix, each with its service's QoS and
/// the configured overrides, each recording its shared memory in the daemon's [`Stats`].
#[derive(Clone)]
pub struct Publishing {
    prefix: String,
    qos: BTreeMap<String, QosConfig>,
    stats: Arc<Stats>,
}

impl Publishing {
    pub fn new(prefix: &str, qos: &BTreeMap<String, QosConfig>, stats: Arc<Stats>) -> Self {
        Publishing { prefix: prefix.to_string(), qos: qos.clone(), stats }
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The QoS `suffix` is created with: `default` with the configured overrides.
    pub fn qos(&self, suffix: &str, default: &OutputQos) -> OutputQos {
        let mut qos = *default;
        if let Some(config) = self.qos.get(suffix) {
            qos.max_subscribers = config.max_subscribers.unwrap_or(qos.max_subscribers);
            qos.subscriber_max_buffer_size =
                config.subscriber_max_buffer_size.unwrap_or(qos.subscriber_max_buffer_size);
        }
        qos
    }

    /// Creates `<prefix>/<suffix>` for samples of at most `max_len` values, with the QoS of
    /// [`Publishing::qos`], and records what it reserves.
    pub fn create<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static>(
        &self,
        suffix: &str,
        max_len: usize,
        default: &OutputQos,
    ) -> Result<SamplePublisher<T, H>, PublishError> {
        let qos = self.qos(suffix, default);
        let publisher = SamplePublisher::create_with_qos(&self.prefix, suffix, max_len, &qos)?;
        self.stats.record_shared_memory(ServiceMemory {
            service: publisher.service().to_string(),
            bytes: publisher.reserved_bytes(),
            max_subscribers: qos.max_subscribers,
            subscriber_max_buffer_size: qos.subscriber_max_buffer_size,
        });
        Ok(publisher)
    }

    /// Creates (or, after a crashed predecessor, takes over) `<prefix>/radio_frame` for frames
    /// of `cells` values.
    pub fn radio_frame(&self, cells: usize) -> Result<RadioFramePublisher, PublishError> {
        self.create(RADIO_FRAME_SERVICE, cells, &OutputQos::RADIO_FRAME)
    }
}
