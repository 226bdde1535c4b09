//! Zero-copy publishing of the per-frame outputs over iceoryx2.
//!
//! Every output (`<prefix>/radio_frame`, `<prefix>/voxel_grid`, ...) is a slice of `T` with a
//! user header `H`, created by the daemon with the radio frame's QoS: safe overflow, so a slow
//! subscriber loses its oldest frames and never blocks the daemon; subscribers only open it.
//! The values are written straight into the loaned shared-memory sample.

use std::mem::MaybeUninit;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use rascene_proto::radio_frame::{service_name, OutputQos, RadioFrameHeader, RADIO_FRAME_SERVICE};
use std::fmt::Debug;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum PublishError {
    #[error("iceoryx2 service {service}: {what}: {detail}")]
    Setup { service: String, what: &'static str, detail: String },
    #[error("iceoryx2 service {service}: cannot loan a sample: {detail}")]
    Loan { service: String, detail: String },
    #[error("iceoryx2 service {service}: cannot send: {detail}")]
    Send { service: String, detail: String },
}

/// The [`PublishError::Setup`] of `service`: `what` failed with `error`.
pub(crate) fn setup_error(service: &str, what: &'static str, error: &dyn Debug) -> PublishError {
    PublishError::Setup { service: service.to_string(), what, detail: format!("{error:?}") }
}

/// The daemon's iceoryx2 node (signals are the daemon's to handle) and the name of `service`.
/// Its root must be the caller's own ([`crate::ipc_root`]): checked before (iceoryx2 says only
/// `InternalError` about another user's) and after (a root made by another user in between).
pub(crate) fn node_and_name(service: &str) -> Result<(Node<ipc::Service>, ServiceName), PublishError> {
    let name: ServiceName = service.try_into().map_err(|e| setup_error(service, "invalid service name", &e))?;
    let root = crate::ipc_root::configured_root();
    let unusable_root = |detail| PublishError::Setup { service: service.to_string(), what: "unusable root", detail };
    crate::ipc_root::check_root(&root).map_err(unusable_root)?;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| setup_error(service, "cannot create the iceoryx2 node", &e))?;
    crate::ipc_root::check_root(&root).map_err(unusable_root)?;
    Ok((node, name))
}

/// The publisher of one output: samples of up to `max_len` values `T` with header `H`.
pub struct SamplePublisher<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> {
    service: String,
    max_len: usize,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
    // Dropped last: ports above need their node.
    _node: Node<ipc::Service>,
}

/// The radio frame's publisher.
pub type RadioFramePublisher = SamplePublisher<f32, RadioFrameHeader>;

impl RadioFramePublisher {
    /// Creates (or, after a crashed predecessor, takes over) `<prefix>/radio_frame` for frames
    /// of `cells` values.
    pub fn new(prefix: &str, cells: usize) -> Result<Self, PublishError> {
        Self::create(prefix, RADIO_FRAME_SERVICE, cells)
    }
}

impl<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> SamplePublisher<T, H> {
    /// Creates (or, after a crashed predecessor, takes over) `<prefix>/<suffix>` for samples of
    /// at most `max_len` values.
    pub fn create(prefix: &str, suffix: &str, max_len: usize) -> Result<Self, PublishError> {
        Self::create_with_qos(prefix, suffix, max_len, &OutputQos::RADIO_FRAME)
    }

    /// [`Self::create`] with the QoS `qos` instead of the radio frame's.
    pub fn create_with_qos(prefix: &str, suffix: &str, max_len: usize, qos: &OutputQos) -> Result<Self, PublishError> {
        let service = service_name(prefix, suffix);
        let (node, name) = node_and_name(&service)?;
        let service_name = service.as_str();
        let setup = |what| move |e: &dyn Debug| setup_error(service_name, what, e);
        // A daemon killed with SIGKILL leaves its node behind; remove it so its service can be reused.
        let _ = node.try_cleanup_dead_nodes();
        let frames = node
            .service_builder(&name)
            .publish_subscribe::<[T]>()
            .user_header::<H>()
            .enable_safe_overflow(true)
            .history_size(qos.history_size)
            .subscriber_max_buffer_size(qos.subscriber_max_buffer_size)
            .max_subscribers(qos.max_subscribers)
            .max_publishers(qos.max_publishers)
            .open_or_create()
            .map_err(|e| setup("cannot create the publish-subscribe service")(&e))?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| setup("cannot create the publisher (is another rascened publishing on this prefix?)")(&e))?;
        let events = node
            .service_builder(&name)
            .event()
            .max_listeners(qos.max_listeners)
            .open_or_create()
            .map_err(|e| setup("cannot create the event service")(&e))?;
        let notifier = events.notifier_builder().create().map_err(|e| setup("cannot create the notifier")(&e))?;
        Ok(SamplePublisher { service, max_len, publisher, notifier, _node: node })
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Connects subscribers that arrived since the last sample and hands them the history: a
    /// service published rarely (the calibration) would otherwise leave a late subscriber
    /// without its history until the next sample.
    pub fn connect_new_subscribers(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        // A failed connection is retried at the next call or sample.
        let _ = self.publisher.update_connections();
    }

    /// Loans a sample of `max_len` values, lets `fill` write every value and finish the
    /// header, sends it and notifies listeners. Returns what `fill` returned.
    pub fn publish<R>(
        &self,
        header: H,
        fill: impl FnOnce(&mut [MaybeUninit<T>], &mut H) -> R,
    ) -> Result<R, PublishError> {
        self.publish_len(self.max_len, header, fill)
    }

    /// [`SamplePublisher::publish`] with a sample of `len` (at most `max_len`) values.
    pub fn publish_len<R>(
        &self,
        len: usize,
        header: H,
        fill: impl FnOnce(&mut [MaybeUninit<T>], &mut H) -> R,
    ) -> Result<R, PublishError> {
        debug_assert!(len <= self.max_len, "sample of {len} values, publisher sized for {}", self.max_len);
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| PublishError::Loan { service: self.service.clone(), detail: format!("{e:?}") })?;
        let mut header = header;
        let result = fill(sample.payload_mut(), &mut header);
        *sample.user_header_mut() = header;
        // SAFETY: `fill` writes every element of the payload (the contract of every output's
        // fill, checked by its tests), so the shared-memory slice is initialised.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| PublishError::Send { service: self.service.clone(), detail: format!("{e:?}") })?;
        // A listener that went away is not the daemon's problem.
        let _ = self.notifier.notify();
        Ok(result)
    }
}
