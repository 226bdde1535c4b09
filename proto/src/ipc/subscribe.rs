//! The consumer's side: a node, and a typed subscriber of `<prefix>/<suffix>` opened with the
//! service's own QoS (the deepest queue it allows).

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::prelude::{ipc, MessagingPattern, Node, NodeBuilder, ServiceName, SignalHandlingMode, ZeroCopySend};
use iceoryx2::service::Service;
use thiserror::Error;

use crate::radio_frame::service_name;

/// A subscriber of samples of `[T]` with header `H`.
pub type SampleSubscriber<T, H> = iceoryx2::port::subscriber::Subscriber<ipc::Service, [T], H>;

/// Why a service could not be subscribed.
#[derive(Debug, Error)]
pub enum SubscribeError {
    #[error("{service}: {what}: {detail}")]
    Iceoryx { service: String, what: &'static str, detail: String },
    #[error("{service} did not appear within {waited:?}: is rascened running with this prefix (its publish.service_prefix)?")]
    NotCreated { service: String, waited: Duration },
}

fn iceoryx_error(service: &str, what: &'static str, error: &dyn Debug) -> SubscribeError {
    SubscribeError::Iceoryx { service: service.to_string(), what, detail: format!("{error:?}") }
}

/// A consumer's node. `signals`: `HandleTerminationRequests` for a program that stops on SIGINT
/// or SIGTERM through `node.wait`, `Disabled` where the program handles its signals itself.
pub fn consumer_node(signals: SignalHandlingMode) -> Result<Node<ipc::Service>, SubscribeError> {
    NodeBuilder::new()
        .signal_handling_mode(signals)
        .create::<ipc::Service>()
        .map_err(|e| iceoryx_error("iceoryx2", "cannot create the node", &e))
}

/// Subscribes `<prefix>/<suffix>` if the service exists, `None` if it does not (yet).
pub fn subscribe<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    suffix: &str,
) -> Result<Option<SampleSubscriber<T, H>>, SubscribeError> {
    let service = service_name(prefix, suffix);
    let name: ServiceName =
        service.as_str().try_into().map_err(|e| iceoryx_error(&service, "invalid service name", &e))?;
    let exists = ipc::Service::does_exist(&name, node.config(), MessagingPattern::PublishSubscribe)
        .map_err(|e| iceoryx_error(&service, "cannot look the service up", &e))?;
    if !exists {
        return Ok(None);
    }
    let opened = node
        .service_builder(&name)
        .publish_subscribe::<[T]>()
        .user_header::<H>()
        .open()
        .map_err(|e| iceoryx_error(&service, "cannot open the service", &e))?;
    // The default buffer is the deepest the service's QoS allows: a consumer held back loses
    // the fewest samples.
    let subscriber =
        opened.subscriber_builder().create().map_err(|e| iceoryx_error(&service, "cannot create a subscriber", &e))?;
    Ok(Some(subscriber))
}

/// [`subscribe`], waiting up to `timeout` for the service to appear (a daemon just started
/// creates its services within a second or two). Ends early with an error when the node is
/// asked to terminate (`SignalHandlingMode::HandleTerminationRequests`).
pub fn subscribe_when_created<T: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend + 'static>(
    node: &Node<ipc::Service>,
    prefix: &str,
    suffix: &str,
    timeout: Duration,
) -> Result<SampleSubscriber<T, H>, SubscribeError> {
    let since = Instant::now();
    when_created(node, timeout, || subscribe(node, prefix, suffix))?
        .ok_or_else(|| SubscribeError::NotCreated { service: service_name(prefix, suffix), waited: since.elapsed() })
}

/// Tries `open` until it finds its service (`Some`), for up to `timeout`; `None` when the time
/// is up or the node is asked to terminate first. An error of `open` ends the wait.
pub fn when_created<R, E>(
    node: &Node<ipc::Service>,
    timeout: Duration,
    mut open: impl FnMut() -> Result<Option<R>, E>,
) -> Result<Option<R>, E> {
    let since = Instant::now();
    loop {
        if let Some(opened) = open()? {
            return Ok(Some(opened));
        }
        if since.elapsed() >= timeout || node.wait(Duration::from_millis(20)).is_err() {
            return Ok(None);
        }
    }
}
