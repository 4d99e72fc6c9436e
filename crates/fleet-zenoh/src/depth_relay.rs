//! The site's depth across the fleet, on the machine: the socket the site's depth sender
//! (`vcrd depth-site`, on the machine's computer) sends to; each datagram — a world message or
//! a piece of the depth — sealed with the key of the station that holds the machine, as the
//! telemetry is, and published to that station alone at `DataLow` with `Drop`. Without a
//! holder nothing goes out. Each station's sealer is its own (the depth's direction), so that
//! no nonce is shared with the link's frames.

use std::collections::BTreeMap;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use fleet::{MachineName, StationName, keys};
use wire::auth::{Sealer, seal_datagram};
use zenoh::Wait as _;
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};

use crate::settings::{SessionError, zerr};

/// Who holds the machine now, as its lease says (read from its announcement).
pub type Holder = Box<dyn Fn() -> Option<StationName> + Send>;

/// The machine's depth relay, running until dropped.
#[derive(Debug)]
pub struct DepthRelay {
    _thread: crate::RelayThread,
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
        let thread = crate::RelayThread::spawn("vcr-relay-depth".into(), move |stop| {
            relay(&socket, &mut ways, &holder, stop);
        })
        .map_err(zerr)?;
        Ok(Self { _thread: thread })
    }
}

fn relay(
    socket: &UdpSocket,
    ways: &mut BTreeMap<StationName, Way>,
    holder: &Holder,
    stop: &AtomicBool,
) {
    let mut buf = vec![0u8; 65_536];
    while !stop.load(Ordering::Relaxed) {
        let Ok(n) = socket.recv(&mut buf) else {
            continue;
        };
        // Without a holder the depth goes nowhere.
        let Some(way) = holder().and_then(|h| ways.get_mut(&h)) else {
            continue;
        };
        let sealed = seal_datagram(&mut way.sealer, &buf[..n]);
        let _ = way.publisher.put(sealed).wait();
    }
}
