//! The fleet surveyed: the machines whose liveliness tokens are declared, each asked for its
//! announcement, joined into the listing `vcrd fleet` prints; and a watch on the tokens that
//! tells a machine gone the moment its token is (its process ended, or its router lost it).

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use fleet::{FleetEntry, MachineAnnouncement, MachineName, keys};
use zenoh::Wait as _;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};

use crate::settings::{SessionError, zerr};

/// The fleet as `session` sees it within `timeout`: every machine whose token is declared,
/// with its announcement and the time that took to come back.
pub fn survey(
    session: &zenoh::Session,
    timeout: Duration,
) -> Result<Vec<FleetEntry>, SessionError> {
    let tokens = session
        .liveliness()
        .get(keys::ALIVE_ALL)
        .timeout(timeout)
        .wait()
        .map_err(zerr)?;
    let mut alive = Vec::new();
    while let Ok(reply) = tokens.recv() {
        if let Some(m) = reply
            .result()
            .ok()
            .and_then(|s| keys::machine_of_alive(s.key_expr().as_str()))
        {
            alive.push(m);
        }
    }
    let asked = Instant::now();
    // Every machine's queryable, each answer kept: Zenoh's default target asks only the one
    // queryable it finds best, and so a survey heard from one machine of many.
    let replies = session
        .get(keys::ANNOUNCEMENT_ALL)
        .target(zenoh::query::QueryTarget::All)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .map_err(zerr)?;
    let mut answers = Vec::new();
    while let Ok(reply) = replies.recv() {
        let round_trip_ms = asked.elapsed().as_secs_f64() * 1e3;
        let Ok(sample) = reply.result() else { continue };
        if let Ok(a) = serde_json::from_slice::<MachineAnnouncement>(&sample.payload().to_bytes()) {
            answers.push((a, round_trip_ms));
        }
    }
    Ok(fleet::announce::listing(&alive, answers))
}

/// One machine's announcement as it stands, if it answers within `timeout`.
pub fn announcement_of(
    session: &zenoh::Session,
    machine: &MachineName,
    timeout: Duration,
) -> Option<MachineAnnouncement> {
    let replies = session
        .get(keys::announcement(machine))
        .timeout(timeout)
        .wait()
        .ok()?;
    let reply = replies.recv().ok()?;
    let sample = reply.result().ok()?;
    serde_json::from_slice(&sample.payload().to_bytes()).ok()
}

/// Whether a machine is in the fleet, and since when, as its token says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Presence {
    pub alive: bool,
    pub since: Instant,
}

/// The machines' tokens, watched: a machine appears when its token is declared and is gone
/// when it is undeclared or its session lost.
pub struct FleetWatch {
    tokens: Subscriber<RingChannelHandler<Sample>>,
    machines: BTreeMap<MachineName, Presence>,
}

impl std::fmt::Debug for FleetWatch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FleetWatch")
            .field("machines", &self.machines)
            .finish_non_exhaustive()
    }
}

impl FleetWatch {
    /// Watches the fleet's tokens, those declared already included.
    pub fn new(session: &zenoh::Session) -> Result<Self, SessionError> {
        let tokens = session
            .liveliness()
            .declare_subscriber(keys::ALIVE_ALL)
            .history(true)
            .with(RingChannel::new(1024))
            .wait()
            .map_err(zerr)?;
        Ok(Self {
            tokens,
            machines: BTreeMap::new(),
        })
    }

    /// Takes the changes that came since the last call.
    pub fn poll(&mut self) -> &BTreeMap<MachineName, Presence> {
        while let Ok(Some(s)) = self.tokens.try_recv() {
            self.note(&s);
        }
        &self.machines
    }

    /// Waits up to `timeout` for the next change, then takes it and any after it.
    pub fn wait(&mut self, timeout: Duration) -> &BTreeMap<MachineName, Presence> {
        if let Ok(Some(s)) = self.tokens.recv_timeout(timeout) {
            self.note(&s);
        }
        self.poll()
    }

    fn note(&mut self, s: &Sample) {
        if let Some(m) = keys::machine_of_alive(s.key_expr().as_str()) {
            let presence = Presence {
                alive: s.kind() == SampleKind::Put,
                since: Instant::now(),
            };
            self.machines.insert(m, presence);
        }
    }
}
