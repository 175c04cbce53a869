//! What goes in and out of a target, and where the messages out go: the [`Outlets`] trait
//! that the Zenoh node implements with publishers (and the tests with a recorder), so that
//! everything above it is free of I/O.

use relnav_wire::{FilterKind, TargetId};

/// Which key a payload arrived on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inbound {
    /// `<prefix>/<target>/camera/pose`.
    Pose,
    /// `<prefix>/<target>/control`.
    Control,
}

/// Where an outgoing message goes: `<prefix>/<target>/estimate/<filter>` or `.../status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutChannel {
    /// One filter's estimates.
    Estimate(FilterKind),
    /// Run status and counters.
    Status,
}

impl OutChannel {
    /// Last key chunk.
    pub fn leaf(self) -> &'static str {
        match self {
            Self::Estimate(k) => k.name(),
            Self::Status => "status",
        }
    }
}

/// An encoded message to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Target it is about.
    pub target: TargetId,
    /// Key leaf.
    pub channel: OutChannel,
    /// Encoded bytes.
    pub bytes: Vec<u8>,
}

/// The messages of one served target, published in order by the one worker serving it.
pub trait TargetOutlet: Send {
    /// Publish these, in order.
    fn publish(&mut self, outs: Vec<Outgoing>);
}

/// Where messages go: a kept outlet per served target, and a one-off put for answers to
/// targets that are not served (refusals), which keep nothing.
pub trait Outlets: Send + Sync {
    /// The outlet of a target that is now served (its publishers declared).
    fn for_target(&self, target: TargetId) -> Box<dyn TargetOutlet>;
    /// Put these once, keeping nothing (must not block: they answer refusals on the
    /// receiving thread).
    fn transient(&self, outs: Vec<Outgoing>);
}
