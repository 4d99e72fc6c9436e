//! An operator station's end of the link over Zenoh: its frames sealed with its own key for
//! this machine on the machine's key expression, the machine's sealed frames back on the
//! station's, and the machine's word on the lease (granted, refused and by whom, lost) kept
//! for the station's status.

use std::time::{Duration, Instant};

use fleet::{LeaseWord, MachineName, StationName, keys};

use crate::arrivals::{Mailbox, frames};
use wire::auth::LinkAuth;
use wire::framing::{Framing, MAX_ENCODED};
use wire::protocol::Message;
use wire::transport::{LinkError, LinkStats, Transport};
use zenoh::Wait as _;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;

/// A machine whose token has not been seen this long after opening is said to be missing.
const NOT_FOUND_AFTER: Duration = Duration::from_secs(3);

/// A station's end of the link to one machine over Zenoh.
pub struct StationEnd {
    machine: MachineName,
    station: StationName,
    framing: Framing,
    commands: Publisher<'static>,
    inbox: Mailbox,
    lease_inbox: Subscriber<RingChannelHandler<Sample>>,
    lease: Option<LeaseWord>,
    /// The machine's liveliness token, watched: whether it is in the fleet at all.
    presence: Subscriber<RingChannelHandler<Sample>>,
    present: bool,
    opened: Instant,
    stats: LinkStats,
    _session: zenoh::Session,
}

impl std::fmt::Debug for StationEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StationEnd")
            .field("machine", &self.machine)
            .field("station", &self.station)
            .field("lease", &self.lease)
            .finish_non_exhaustive()
    }
}

impl StationEnd {
    /// Opens `station`'s end of the link to `machine` with its key for it (this end sends
    /// uplink).
    pub fn open(
        session: zenoh::Session,
        machine: MachineName,
        station: StationName,
        auth: LinkAuth,
    ) -> Result<Self, LinkError> {
        let err = |e: zenoh::Error| LinkError::Open {
            device: format!("zenoh {machine}"),
            why: e.to_string(),
        };
        let commands = session
            .declare_publisher(keys::to_machine(&machine, &station))
            .priority(Priority::RealTime)
            .express(true)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(err)?;
        let inbox =
            Mailbox::declare(&session, keys::to_station(&machine, &station)).map_err(err)?;
        let lease_inbox = session
            .declare_subscriber(keys::lease(&machine, &station))
            .with(RingChannel::new(8))
            .wait()
            .map_err(err)?;
        let presence = session
            .liveliness()
            .declare_subscriber(keys::alive(&machine))
            .history(true)
            .with(RingChannel::new(8))
            .wait()
            .map_err(err)?;
        Ok(Self {
            presence,
            present: false,
            opened: Instant::now(),
            framing: Framing::authenticated(auth),
            commands,
            inbox,
            lease_inbox,
            lease: None,
            stats: LinkStats::default(),
            machine,
            station,
            _session: session,
        })
    }

    /// The machine's latest word on this station's lease; `None` before any. Words come sealed
    /// with this station's key; an unsealed one is taken only where it says the station's
    /// frames fail their tag (a station with the wrong key cannot open the machine's words)
    /// and nothing sealed has said otherwise. Any other is counted as foreign and dropped.
    pub fn lease(&mut self) -> Option<&LeaseWord> {
        while let Ok(Some(s)) = self.lease_inbox.try_recv() {
            let bytes = s.payload().to_bytes();
            let word = match self.framing.decoder.open_datagram(&bytes) {
                Ok(plain) => serde_json::from_slice::<LeaseWord>(&plain).ok(),
                Err(_) => serde_json::from_slice::<LeaseWord>(&bytes)
                    .ok()
                    .filter(|w| *w == LeaseWord::Unauthenticated)
                    .filter(|_| matches!(self.lease, None | Some(LeaseWord::Unauthenticated))),
            };
            match word {
                Some(w) => self.lease = Some(w),
                None => self.stats.foreign += 1,
            }
        }
        self.lease.as_ref()
    }

    fn io(&self, e: impl std::fmt::Display) -> LinkError {
        LinkError::Io {
            device: format!("zenoh {}", self.machine),
            source: std::io::Error::other(e.to_string()),
        }
    }

    fn take(&mut self, sample: &Sample) {
        let bytes = sample.payload().to_bytes();
        for frame in frames(&bytes) {
            if let Ok(m) = self.framing.decoder.decode(frame) {
                // Only the holder is sent telemetry, sealed to it: this station holds the
                // machine, whether or not the word of the grant reached it (a word sent
                // before its subscription was known is not sent again).
                if matches!(m, Message::Telemetry(_)) && self.lease != Some(LeaseWord::Granted) {
                    self.lease();
                    self.lease = Some(LeaseWord::Granted);
                }
                self.inbox.push(m, &mut self.stats);
            }
        }
    }
}

impl Transport for StationEnd {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        let mut out = [0u8; MAX_ENCODED];
        let n = self.framing.encode(msg, &mut out);
        self.commands
            .put(out[..n].to_vec())
            .wait()
            .map_err(|e| self.io(e))?;
        self.stats.sent += 1;
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.inbox.pop(&mut self.stats) {
                return Ok(Some(m));
            }
            match self.inbox.next(deadline) {
                Ok(Some(s)) => self.take(&s),
                Ok(None) => return Ok(None),
                Err(e) => return Err(self.io(e)),
            }
        }
    }

    fn stats(&self) -> LinkStats {
        LinkStats {
            framing: Some(self.framing.decoder.stats()),
            ..self.stats
        }
    }

    fn standing(&mut self) -> Option<String> {
        let machine = self.machine.clone();
        while let Ok(Some(s)) = self.presence.try_recv() {
            self.present = s.kind() == zenoh::sample::SampleKind::Put;
        }
        if !self.present && self.opened.elapsed() >= NOT_FOUND_AFTER {
            return Some(format!(
                "{machine}: not in the fleet: no machine of that name has declared itself \
                 (is it running, and are the routers connected?)"
            ));
        }
        self.lease().map(|w| match w {
            LeaseWord::Granted => format!("{machine}: lease granted"),
            LeaseWord::Refused { why, .. } => format!("{machine}: lease refused: {why}"),
            LeaseWord::Lost => format!("{machine}: lease lost: silent for longer than the lease"),
            LeaseWord::Unauthenticated => format!(
                "{machine}: frames refused: not sealed with the key the machine holds for this \
                 station (`[link] key_file`)"
            ),
        })
    }
}
