//! The publisher's side of the daemon's services: a typed publisher of `<prefix>/<suffix>`
//! created with its service's QoS, and the sample it loans, filled in place in shared memory.
//!
//! Every service is created with safe overflow, so a slow subscriber loses its oldest samples
//! and never blocks the publisher; subscribers only open it. iceoryx2 0.10 reserves a
//! publisher's shared memory when it is created, for every sample the QoS allows at once
//! ([`OutputQos::reserved_samples`]); [`SamplePublisher::reserved_bytes`] says how much.

use std::fmt::Debug;
use std::mem::MaybeUninit;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use thiserror::Error;

use crate::radio_frame::{service_name, OutputQos, RadioFrameHeader};

#[derive(Debug, Error)]
pub enum PublishError {
    #[error("iceoryx2 service {service}: {what}: {detail}")]
    Setup { service: String, what: &'static str, detail: String },
    #[error("iceoryx2 service {service}: cannot loan a sample: {detail}")]
    Loan { service: String, detail: String },
    #[error("iceoryx2 service {service}: cannot send: {detail}")]
    Send { service: String, detail: String },
    #[error(
        "prefix {prefix} is taken: another rascened or rascene replay publishes on it (it holds \
         {prefix}/{CLAIM_SERVICE}); stop that one, or give this one another prefix"
    )]
    PrefixTaken { prefix: String },
}

/// Service name suffix of a prefix's claim ([`claim_prefix`]): an event service that admits
/// one notifier, the claiming program's.
pub const CLAIM_SERVICE: &str = "claim";

/// Held by the one program that publishes on `<prefix>/...` (the daemon, or a replay standing
/// in for it) for as long as it runs. The services themselves admit a second publisher, a
/// relay's (the Zenoh tunnel needs a port of its own), so they cannot keep a second daemon
/// off; the claim does, before it touches the board. Dropped (or its process dead: the next
/// claimant removes dead nodes first), the prefix is free again.
pub struct PrefixClaim {
    // Dropped before its node.
    _notifier: Notifier<ipc::Service>,
    _node: Node<ipc::Service>,
}

/// Claims `prefix`; [`PublishError::PrefixTaken`] while another live program holds it.
pub fn claim_prefix(prefix: &str) -> Result<PrefixClaim, PublishError> {
    let service = service_name(prefix, CLAIM_SERVICE);
    let (node, name) = service_node(&service)?;
    // A claimant killed with SIGKILL leaves its node, and its notifier, behind.
    let _ = node.try_cleanup_dead_nodes();
    let events = node
        .service_builder(&name)
        .event()
        .max_notifiers(1)
        .open_or_create()
        .map_err(|e| setup_error(&service, "cannot create the claim's event service", &e))?;
    let notifier = events.notifier_builder().create().map_err(|e| match e {
        iceoryx2::port::notifier::NotifierCreateError::ExceedsMaxSupportedNotifiers => {
            PublishError::PrefixTaken { prefix: prefix.to_string() }
        }
        other => setup_error(&service, "cannot create the claim's notifier", &other),
    })?;
    Ok(PrefixClaim { _notifier: notifier, _node: node })
}

/// The [`PublishError::Setup`] of `service`: `what` failed with `error`.
pub fn setup_error(service: &str, what: &'static str, error: &dyn Debug) -> PublishError {
    PublishError::Setup { service: service.to_string(), what, detail: format!("{error:?}") }
}

/// A service's own iceoryx2 node (signals are the program's to handle) and the name of
/// `service`. Its root must be the caller's own ([`super::root`]): checked before (iceoryx2 says
/// only `InternalError` about another user's) and after (a root made by another user in between).
pub fn service_node(service: &str) -> Result<(Node<ipc::Service>, ServiceName), PublishError> {
    let name: ServiceName = service.try_into().map_err(|e| setup_error(service, "invalid service name", &e))?;
    let root = super::root::configured_root();
    let unusable_root = |e: super::root::RootError| PublishError::Setup {
        service: service.to_string(),
        what: "unusable root",
        detail: e.to_string(),
    };
    super::root::check_root(&root).map_err(unusable_root)?;
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| setup_error(service, "cannot create the iceoryx2 node", &e))?;
    super::root::check_root(&root).map_err(unusable_root)?;
    Ok((node, name))
}

/// The publisher of one output: samples of up to `max_len` values `T` with header `H`.
pub struct SamplePublisher<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> {
    service: String,
    max_len: usize,
    /// Bytes of samples the publisher's shared memory holds.
    reserved_bytes: u64,
    publisher: Publisher<ipc::Service, [T], H>,
    notifier: Notifier<ipc::Service>,
    // Dropped last: ports above need their node.
    _node: Node<ipc::Service>,
}

/// The radio frame's publisher.
pub type RadioFramePublisher = SamplePublisher<f32, RadioFrameHeader>;

impl<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> SamplePublisher<T, H> {
    /// Creates (or, after a crashed predecessor, takes over) `<prefix>/<suffix>` for samples of
    /// at most `max_len` values with the QoS `qos` (the daemon's `Publishing` adds the configured
    /// overrides and counts the memory).
    pub fn create_with_qos(prefix: &str, suffix: &str, max_len: usize, qos: &OutputQos) -> Result<Self, PublishError> {
        let service = service_name(prefix, suffix);
        let (node, name) = service_node(&service)?;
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
            .subscriber_max_borrowed_samples(OutputQos::SUBSCRIBER_MAX_BORROWED_SAMPLES)
            .open_or_create()
            .map_err(|e| setup("cannot create the publish-subscribe service")(&e))?;
        let publisher = frames
            .publisher_builder()
            .initial_max_slice_len(max_len)
            .max_loaned_samples(OutputQos::PUBLISHER_MAX_LOANED_SAMPLES)
            .allocation_strategy(AllocationStrategy::Static)
            .create()
            .map_err(|e| {
                setup("cannot create the publisher (are a daemon and two relays publishing on this prefix?)")(&e)
            })?;
        let events = node
            .service_builder(&name)
            .event()
            .max_listeners(qos.max_listeners)
            .open_or_create()
            .map_err(|e| setup("cannot create the event service")(&e))?;
        let notifier = events.notifier_builder().create().map_err(|e| setup("cannot create the notifier")(&e))?;
        let sample_bytes = std::mem::size_of::<H>() + max_len * std::mem::size_of::<T>();
        let reserved_bytes = (qos.reserved_samples() * sample_bytes) as u64;
        Ok(SamplePublisher { service, max_len, reserved_bytes, publisher, notifier, _node: node })
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Bytes of samples the publisher's shared memory holds (iceoryx2's own per-sample
    /// bookkeeping not counted).
    pub fn reserved_bytes(&self) -> u64 {
        self.reserved_bytes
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
        let mut header = header;
        let mut loan = self.loan_len(len, H::default())?;
        let result = fill(loan.payload_mut(), &mut header);
        *loan.header_mut() = header;
        // SAFETY: `fill` writes every element of the payload (the contract of every output's
        // fill, checked by its tests).
        unsafe { loan.send() }?;
        Ok(result)
    }

    /// Loans a sample of `max_len` values with `header`, to be filled in place and sent.
    pub fn loan(&self, header: H) -> Result<Loan<'_, T, H>, PublishError> {
        self.loan_len(self.max_len, header)
    }

    /// [`SamplePublisher::loan`] of `len` (at most `max_len`) values.
    pub fn loan_len(&self, len: usize, header: H) -> Result<Loan<'_, T, H>, PublishError> {
        debug_assert!(len <= self.max_len, "sample of {len} values, publisher sized for {}", self.max_len);
        let mut sample = self
            .publisher
            .loan_slice_uninit(len)
            .map_err(|e| PublishError::Loan { service: self.service.clone(), detail: format!("{e:?}") })?;
        *sample.user_header_mut() = header;
        Ok(Loan { publisher: self, sample })
    }
}

/// A sample on loan in shared memory: filled in place, then sent (dropped unsent, it goes back
/// to the publisher and no subscriber sees it).
pub struct Loan<'p, T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> {
    publisher: &'p SamplePublisher<T, H>,
    sample: iceoryx2::sample_mut_uninit::SampleMutUninit<ipc::Service, [MaybeUninit<T>], H>,
}

impl<T: Debug + ZeroCopySend + 'static, H: Debug + Default + ZeroCopySend + 'static> Loan<'_, T, H> {
    pub fn payload_mut(&mut self) -> &mut [MaybeUninit<T>] {
        self.sample.payload_mut()
    }

    pub fn header_mut(&mut self) -> &mut H {
        self.sample.user_header_mut()
    }

    pub fn header(&self) -> &H {
        self.sample.user_header()
    }

    /// The payload as written so far.
    ///
    /// # Safety
    /// Every element must have been written.
    pub unsafe fn payload_assume_init(&self) -> &[T] {
        let payload = self.sample.payload();
        // SAFETY: the caller wrote every element; `MaybeUninit<T>` has the layout of `T`.
        unsafe { std::slice::from_raw_parts(payload.as_ptr().cast::<T>(), payload.len()) }
    }

    /// Sends the sample and notifies the listeners.
    ///
    /// # Safety
    /// Every element of the payload must have been written.
    pub unsafe fn send(self) -> Result<(), PublishError> {
        let publisher = self.publisher;
        // SAFETY: the caller wrote every element, so the shared-memory slice is initialised.
        let sample = unsafe { self.sample.assume_init() };
        sample
            .send()
            .map_err(|e| PublishError::Send { service: publisher.service.clone(), detail: format!("{e:?}") })?;
        // A listener that went away is not the daemon's problem.
        let _ = publisher.notifier.notify();
        Ok(())
    }
}
