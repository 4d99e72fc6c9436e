//! What a link end has received: its subscriber's samples, waited on to the microsecond the
//! caller allows, and the messages opened from them that the caller has not taken yet, of
//! which the oldest goes first when too many wait.

use std::collections::VecDeque;
use std::time::Instant;

use wire::protocol::Message;
use wire::transport::LinkStats;
use zenoh::Wait as _;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// Samples held between `recv` calls before the oldest is dropped (commands: the newest wins).
const SAMPLES: usize = 256;
/// Messages opened but not yet taken.
const PENDING: usize = 64;

pub(crate) struct Mailbox {
    subscriber: Subscriber<RingChannelHandler<Sample>>,
    pending: VecDeque<Message>,
}

impl Mailbox {
    pub(crate) fn declare(session: &zenoh::Session, key: String) -> zenoh::Result<Self> {
        Ok(Self {
            subscriber: session
                .declare_subscriber(key)
                .with(RingChannel::new(SAMPLES))
                .wait()?,
            pending: VecDeque::with_capacity(PENDING),
        })
    }

    /// Keeps an opened message for the caller.
    pub(crate) fn push(&mut self, m: Message, stats: &mut LinkStats) {
        if self.pending.len() == PENDING {
            self.pending.pop_front();
            stats.pending_dropped += 1;
        }
        self.pending.push_back(m);
    }

    /// The oldest message not yet taken, counted as received.
    pub(crate) fn pop(&mut self, stats: &mut LinkStats) -> Option<Message> {
        let m = self.pending.pop_front()?;
        stats.received += 1;
        Some(m)
    }

    /// The next sample, waiting until `deadline` at most (past it, only one already there).
    pub(crate) fn next(&self, deadline: Instant) -> zenoh::Result<Option<Sample>> {
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            self.subscriber.try_recv()
        } else {
            self.subscriber.recv_timeout(left)
        }
    }
}

/// The frames of one sample's payload (normally one), without their delimiters.
pub(crate) fn frames(payload: &[u8]) -> impl Iterator<Item = &[u8]> {
    payload.split(|&b| b == 0).filter(|f| !f.is_empty())
}
