//! The daemon's services over iceoryx2 (feature `ipc`), both sides in one place: the typed
//! publishers the daemon and a replay create ([`SamplePublisher`]), the typed subscribers the
//! user tool, the tests and any Rust consumer open ([`subscribe`]), and the check that the
//! iceoryx2 root is the publisher's own ([`root`]).

mod publish;
pub mod root;
mod subscribe;

pub use publish::{
    claim_prefix, service_node, setup_error, Loan, PrefixClaim, PublishError, RadioFramePublisher, SamplePublisher,
    CLAIM_SERVICE,
};
pub use subscribe::{consumer_node, subscribe, subscribe_when_created, when_created, SampleSubscriber, SubscribeError};
