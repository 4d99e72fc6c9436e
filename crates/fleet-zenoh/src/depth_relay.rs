//! The site's depth across the fleet, on the machine: the socket the site's depth sender
//! (`vcrd depth-site`, on the machine's computer) sends to; each datagram — a world message or
//! a piece of the depth — sealed with the key of the station that holds the machine, as the
//! telemetry is, and published to that station alone at `DataLow` with `Drop`. Without a
//! holder nothing goes out. Each station's sealer is its own (the depth's direction), so that
//! no nonce is shared with the link's frames.

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use fleet::{MachineName, StationName, keys};
use wire::auth::{Sealer, seal_datagram};
use zenoh::Wait as _;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use crate::settings::{SessionError, zerr};

/// Who holds the machine now, as its lease says: shared with the depth's thread.
pub type Holder = Arc<Mutex<Option<StationName>>>;

/// What the depth's relay has done.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct DepthRelayStats {
    /// Datagrams sealed to the holder and published.
    pub relayed: u64,
    /// Datagrams that came while nobody held the machine, dropped.
    pub unheld: u64,
}

/// The machine's depth relay, running until dropped.
pub struct DepthRelay {
    stop: Arc<AtomicBool>,
    counts: Arc<[AtomicU64; 2]>,
    thread: Option<JoinHandle<()>>,
}

impl std::fmt::Debug for DepthRelay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DepthRelay")
            .field("stats", &self.stats())
            .finish_non_exhaustive()
    }
}

/// One station's way: its sealer for the depth and its publisher.
struct Way {
    sealer: Sealer,
    publisher: Publisher<'static>,
}

impl DepthRelay {
    /// Relays what `socket` receives to whichever of `stations` `holder` names.
    pub fn start(
        session: &zenoh::Session,
        machine: &MachineName,
        socket: UdpSocket,
        stations: Vec<(StationName, Sealer)>,
        holder: Holder,
    ) -> Result<Self, SessionError> {
        socket
            .set_read_timeout(Some(Duration::from_millis(100)))
            .map_err(zerr)?;
        let mut ways = BTreeMap::new();
        for (station, sealer) in stations {
            let publisher = session
                .declare_publisher(keys::depth(machine, &station))
                .priority(Priority::DataLow)
                .congestion_control(CongestionControl::Drop)
                .wait()
                .map_err(zerr)?;
            ways.insert(station, Way { sealer, publisher });
        }
        let stop = Arc::new(AtomicBool::new(false));
        let counts = Arc::new([AtomicU64::new(0), AtomicU64::new(0)]);
        let thread = {
            let (stop, counts) = (stop.clone(), counts.clone());
            std::thread::Builder::new()
                .name("vcr-relay-depth".into())
                .spawn(move || relay(&socket, &mut ways, &holder, (&stop, &counts)))
                .map_err(zerr)?
        };
        Ok(Self {
            stop,
            counts,
            thread: Some(thread),
        })
    }

    pub fn stats(&self) -> DepthRelayStats {
        DepthRelayStats {
            relayed: self.counts[0].load(Ordering::Relaxed),
            unheld: self.counts[1].load(Ordering::Relaxed),
        }
    }
}

impl Drop for DepthRelay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn relay(
    socket: &UdpSocket,
    ways: &mut BTreeMap<StationName, Way>,
    holder: &Holder,
    (stop, counts): (&AtomicBool, &[AtomicU64; 2]),
) {
    let mut buf = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok(n) = socket.recv(&mut buf) else {
            continue;
        };
        let held = holder
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone();
        let Some(way) = held.and_then(|h| ways.get_mut(&h)) else {
            counts[1].fetch_add(1, Ordering::Relaxed);
            continue;
        };
        let sealed = seal_datagram(&mut way.sealer, &buf[..n]);
        if way.publisher.put(sealed).wait().is_ok() {
            counts[0].fetch_add(1, Ordering::Relaxed);
        }
    }
}
