//! A machine's end of the link over Zenoh. Every station's frames arrive on the machine's
//! key expression, each under its station's own key (`fleet::keys::to_machine`); a frame is
//! opened only with the key of the station its key expression names, so that a station without
//! credentials, a forged frame, a replayed one and one reflected from the other direction are
//! all refused (counted) before the lease or the controller sees them. The lease is decided
//! here (`fleet::LeaseBook`); only its holder's frames reach the controller, and telemetry is
//! sealed to the holder alone. The machine's liveliness token and its announcement's
//! queryable live as long as this end.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use fleet::{LeaseBook, LeaseEvent, LeaseWord, MachineAnnouncement, MachineName, MachineState};
use fleet::{StationName, keys};
use wire::auth::{AuthError, LinkAuth};
use wire::framing::{FrameError, Framing, MAX_ENCODED};
use wire::protocol::Message;
use wire::transport::{LinkError, LinkStats, Transport};
use zenoh::Wait as _;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::Queryable;
use zenoh::sample::Sample;

use crate::arrivals::{Mailbox, frames};
use crate::micros_since;

/// A refused station is told why at most this often.
const REFUSAL_EVERY_US: u64 = 1_000_000;

/// What the machine's end refused, for its log and the tests.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MachineEndStats {
    /// Frames on a station's key for which the machine holds no key.
    pub unknown_station: u64,
    /// Authenticated frames of a station that does not hold the lease.
    pub refused: u64,
    pub granted: u64,
    pub lost: u64,
}

/// One station the machine has a key for.
struct Peer {
    framing: Framing,
    to_station: Publisher<'static>,
    lease_word: Publisher<'static>,
    told_refusal_us: Option<u64>,
}

impl Peer {
    /// Tells the station a word on its lease, sealed with its key as the telemetry is (one
    /// counter for both), so that no other member of the fleet can tell it a false one. The
    /// word that its frames fail their tag goes plain: a station with the wrong key could
    /// not open it.
    fn say(&mut self, word: &LeaseWord) {
        let json = word.to_json().into_bytes();
        let bytes = match word {
            LeaseWord::Unauthenticated => json,
            _ => self.framing.seal_datagram(&json).unwrap_or(json),
        };
        let _ = self.lease_word.put(bytes).wait();
    }
}

/// What the announcement's queryable reads.
struct AnnouncedState {
    announcement: MachineAnnouncement,
    telemetry_at: Option<Instant>,
}

/// The machine's end of the link over Zenoh.
pub struct MachineEnd {
    machine: MachineName,
    inbox: Mailbox,
    peers: BTreeMap<StationName, Peer>,
    lease: LeaseBook,
    shown: Arc<Mutex<AnnouncedState>>,
    start: Instant,
    stats: LinkStats,
    fleet: MachineEndStats,
    /// The machine's cameras, each relayed onto the fleet.
    cameras: Vec<crate::CameraRelay>,
    /// The site's depth, sealed to the holder, where the machine has it.
    depth: Option<crate::DepthRelay>,
    _token: LivelinessToken,
    _queryable: Queryable<()>,
    // Declared last: dropped after everything declared on it.
    _session: zenoh::Session,
}

impl std::fmt::Debug for MachineEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MachineEnd")
            .field("machine", &self.machine)
            .field("holder", &self.lease.holder())
            .finish_non_exhaustive()
    }
}

fn zenoh_error(machine: &MachineName, e: impl std::fmt::Display) -> LinkError {
    LinkError::Open {
        device: format!("zenoh {machine}"),
        why: e.to_string(),
    }
}

/// A publisher of the link's own traffic: real-time priority, express (not batched), and
/// blocking rather than dropped when the network is congested — pictures give way, never this.
fn link_publisher(session: &zenoh::Session, key: String) -> zenoh::Result<Publisher<'static>> {
    session
        .declare_publisher(key)
        .priority(Priority::RealTime)
        .express(true)
        .congestion_control(CongestionControl::Block)
        .wait()
}

impl MachineEnd {
    /// Joins the fleet as `announcement.machine` with a key for each station that may take it
    /// (this end sends downlink), the lease lasting `lease` past a holder's last frame.
    pub fn open(
        session: zenoh::Session,
        announcement: MachineAnnouncement,
        stations: Vec<(StationName, LinkAuth)>,
        lease: Duration,
    ) -> Result<Self, LinkError> {
        let machine = announcement.machine.clone();
        let err = |e: zenoh::Error| zenoh_error(&machine, e);
        let inbox = Mailbox::declare(&session, keys::to_machine_all(&machine)).map_err(err)?;
        let mut peers = BTreeMap::new();
        for (station, auth) in stations {
            let peer = Peer {
                framing: Framing::authenticated(auth),
                to_station: link_publisher(&session, keys::to_station(&machine, &station))
                    .map_err(err)?,
                lease_word: link_publisher(&session, keys::lease(&machine, &station))
                    .map_err(err)?,
                told_refusal_us: None,
            };
            peers.insert(station, peer);
        }
        let shown = Arc::new(Mutex::new(AnnouncedState {
            announcement,
            telemetry_at: None,
        }));
        let token = session
            .liveliness()
            .declare_token(keys::alive(&machine))
            .wait()
            .map_err(err)?;
        let queryable =
            declare_announcement(&session, &machine, Arc::clone(&shown)).map_err(err)?;
        Ok(Self {
            machine,
            inbox,
            peers,
            lease: LeaseBook::new(lease),
            shown,
            start: Instant::now(),
            stats: LinkStats::default(),
            fleet: MachineEndStats::default(),
            cameras: Vec::new(),
            depth: None,
            _token: token,
            _queryable: queryable,
            _session: session,
        })
    }

    /// The end with the machine's cameras relayed, each from the socket it sends to.
    pub fn carrying(
        mut self,
        cameras: Vec<(String, std::net::UdpSocket)>,
    ) -> Result<Self, LinkError> {
        for (camera, socket) in cameras {
            let relay = crate::CameraRelay::machine(&self._session, &self.machine, &camera, socket)
                .map_err(|e| zenoh_error(&self.machine, format!("camera `{camera}`: {e}")))?;
            self.cameras.push(relay);
        }
        Ok(self)
    }

    /// The end with the site's depth relayed from `socket` to the holder, sealed with each
    /// station's own sealer for it.
    pub fn carrying_depth(
        mut self,
        socket: std::net::UdpSocket,
        sealers: Vec<(StationName, wire::auth::Sealer)>,
    ) -> Result<Self, LinkError> {
        let shown = Arc::clone(&self.shown);
        let holder = Box::new(move || {
            shown
                .lock()
                .ok()
                .and_then(|s| s.announcement.holder.clone())
        });
        let relay =
            crate::DepthRelay::start(&self._session, &self.machine, socket, sealers, holder)
                .map_err(|e| zenoh_error(&self.machine, format!("the depth: {e}")))?;
        self.depth = Some(relay);
        Ok(self)
    }

    pub fn holder(&self) -> Option<&StationName> {
        self.lease.holder()
    }

    pub fn fleet_stats(&self) -> MachineEndStats {
        self.fleet
    }

    /// Opens one frame on `station`'s key and puts it before the lease.
    fn take(&mut self, sample: &Sample) {
        let station = keys::station_of(&self.machine, sample.key_expr().as_str());
        let Some((station, peer)) = station.and_then(|s| self.peers.get_mut(&s).map(|p| (s, p)))
        else {
            self.fleet.unknown_station += 1;
            self.stats.foreign += 1;
            return;
        };
        let bytes = sample.payload().to_bytes();
        let mut opened = Vec::new();
        let mut forged = false;
        for frame in frames(&bytes) {
            match peer.framing.decoder.decode(frame) {
                Ok(m) => opened.push(m),
                Err(FrameError::Auth(AuthError::Tag)) => forged = true,
                Err(_) => {}
            }
        }
        if forged {
            // Said to the station the key names, so that one configured with the wrong key
            // learns why nothing moves; a forger learns only that its frame failed.
            let now_us = micros_since(self.start);
            self.tell(&station, LeaseWord::Unauthenticated, now_us);
        }
        for mut msg in opened {
            let now_us = micros_since(self.start);
            let admission = self.lease.admit(&station, &mut msg, now_us);
            for event in admission.events.into_iter().flatten() {
                self.lease_changed(event);
            }
            match admission.verdict {
                Ok(()) => self.inbox.push(msg, &mut self.stats),
                Err(why) => self.refuse(&station, &why, now_us),
            }
        }
    }

    fn refuse(&mut self, station: &StationName, why: &fleet::Refusal, now_us: u64) {
        self.fleet.refused += 1;
        self.stats.refused += 1;
        let word = LeaseWord::Refused {
            why: why.to_string(),
            holder: self.lease.holder().cloned(),
        };
        self.tell(station, word, now_us);
    }

    /// Tells `station` a word at most once a second.
    fn tell(&mut self, station: &StationName, word: LeaseWord, now_us: u64) {
        let Some(peer) = self.peers.get_mut(station) else {
            return;
        };
        if peer
            .told_refusal_us
            .is_some_and(|t| now_us.saturating_sub(t) < REFUSAL_EVERY_US)
        {
            return;
        }
        peer.told_refusal_us = Some(now_us);
        peer.say(&word);
    }

    fn lease_changed(&mut self, event: LeaseEvent) {
        let (station, word, holder) = match event {
            LeaseEvent::Granted(s) => {
                self.fleet.granted += 1;
                (s.clone(), LeaseWord::Granted, Some(s))
            }
            LeaseEvent::Lost(s) => {
                self.fleet.lost += 1;
                (s, LeaseWord::Lost, None)
            }
        };
        if let Ok(mut shown) = self.shown.lock() {
            shown.announcement.holder = holder;
        }
        if let Some(peer) = self.peers.get_mut(&station) {
            peer.told_refusal_us = None;
            peer.say(&word);
        }
    }
}

/// The queryable that answers with the machine's announcement as it stands.
fn declare_announcement(
    session: &zenoh::Session,
    machine: &MachineName,
    shown: Arc<Mutex<AnnouncedState>>,
) -> zenoh::Result<Queryable<()>> {
    session
        .declare_queryable(keys::announcement(machine))
        .callback(move |query| {
            let text = match shown.lock() {
                Ok(s) => {
                    let mut a = s.announcement.clone();
                    a.telemetry_age_ms = s.telemetry_at.map(|t| t.elapsed().as_millis() as u64);
                    a.to_json()
                }
                Err(_) => return,
            };
            let _ = query.reply(query.key_expr().clone(), text).wait();
        })
        .wait()
}

impl Transport for MachineEnd {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        if let Message::Telemetry(t) = msg {
            self.lease.measured(t);
            if let Ok(mut shown) = self.shown.lock() {
                shown.announcement.state = MachineState::of(t);
                shown.telemetry_at = Some(Instant::now());
            }
        }
        let Some(peer) = self.lease.holder().and_then(|h| self.peers.get_mut(h)) else {
            // Nobody holds the machine: its telemetry is nobody's.
            return Ok(());
        };
        let mut out = [0u8; MAX_ENCODED];
        let n = peer.framing.encode(msg, &mut out);
        match peer.to_station.put(out[..n].to_vec()).wait() {
            Ok(()) => self.stats.sent += 1,
            Err(_) => self.stats.write_errors += 1,
        }
        Ok(())
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(event) = self.lease.expire(micros_since(self.start)) {
                self.lease_changed(event);
            }
            if let Some(m) = self.inbox.pop(&mut self.stats) {
                return Ok(Some(m));
            }
            match self.inbox.next(deadline) {
                Ok(Some(s)) => self.take(&s),
                Ok(None) => return Ok(None),
                Err(e) => return Err(zenoh_error(&self.machine, e)),
            }
        }
    }

    fn stats(&self) -> LinkStats {
        let mut framing = wire::framing::DecoderStats::default();
        for p in self.peers.values() {
            framing.add(&p.framing.decoder.stats());
        }
        LinkStats {
            framing: Some(framing),
            ..self.stats
        }
    }
}
