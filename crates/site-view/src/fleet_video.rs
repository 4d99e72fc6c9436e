//! A machine's own camera over the fleet, on the station: the fleet's Zenoh session joined and
//! the machine's announcement asked for the camera's SDP (again each second while the router
//! or the machine is not there, saying why meanwhile); then the camera's pictures relayed from
//! the fleet to the receiver's own socket and its feedback back, so that it is received as
//! any camera its SDP describes.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use fleet::MachineName;
use fleet_zenoh::{CameraRelay, OpenSession as _, ZenohSettings};
use video::sdp::StreamDescription;

/// A fleet stream's picture gate, asked by its relay and read for the summary.
pub(crate) type SharedGate = std::sync::Arc<std::sync::Mutex<fleet::picture_gate::PictureGate>>;

/// The relay's gate for a stream over the fleet: taken while the link's round trip (the
/// display's, from the predictor) allows; `note` told why each time it pauses (each time it
/// is asked while paused) and `None` once it takes the stream again.
pub(crate) fn link_first(
    gate: SharedGate,
    display: control::records::Display,
    clock: wire::MonotonicClock,
    mut note: impl FnMut(Option<fleet::picture_gate::Paused>) + Send + 'static,
) -> fleet_zenoh::camera_relay::PictureTaking {
    use wire::Clock as _;
    let mut was_taking = true;
    Box::new(move || {
        let now = clock.now_us();
        let rtt = display.lock().ok().and_then(|d| d.round_trip_us);
        let Ok(mut g) = gate.lock() else {
            return true;
        };
        let taking = g.update(now, rtt);
        match (taking, g.paused(now, rtt.unwrap_or_default())) {
            (false, Some(p)) => note(Some(p)),
            (true, _) if !was_taking => note(None),
            _ => {}
        }
        was_taking = taking;
        taking
    })
}

/// How long one ask for the announcement waits, and the pause before the next.
const ASK_EVERY: Duration = Duration::from_secs(1);

/// A machine's camera found on the fleet: the session it was found on and its stream.
pub(crate) struct FleetCamera {
    session: fleet_zenoh::Session,
    machine: MachineName,
    pub(crate) description: StreamDescription,
}

impl FleetCamera {
    /// The camera's pictures relayed from the fleet to `receiver` while `gate` says so, its
    /// feedback back.
    pub(crate) fn relay_to(
        &self,
        camera: &str,
        receiver: SocketAddr,
        gate: fleet_zenoh::camera_relay::PictureTaking,
    ) -> Result<CameraRelay, String> {
        CameraRelay::station(&self.session, &self.machine, camera, receiver, gate)
            .map_err(|e| format!("relaying from the fleet: {e}"))
    }
}

/// Camera `camera` of the machine `settings` name, once the fleet's router and the machine's
/// announcement are there; None if `stop` comes first. What is awaited goes to `note`.
pub(crate) fn wait_for_camera(
    settings: &ZenohSettings,
    camera: &str,
    stop: &AtomicBool,
    note: impl Fn(String),
) -> Option<FleetCamera> {
    let machine = match MachineName::new(&settings.machine) {
        Ok(m) => m,
        Err(e) => {
            note(e.to_string());
            return None;
        }
    };
    let session = open_until(settings, stop, &note)?;
    while !stop.load(Ordering::SeqCst) {
        let why = match fleet_zenoh::survey::announcement_of(&session, &machine, ASK_EVERY) {
            None => format!("waiting for machine {machine}'s announcement"),
            Some(a) => match a.cameras.iter().find(|c| c.name == camera) {
                None => format!("machine {machine} announces no camera of this name"),
                Some(c) => match StreamDescription::parse(&c.sdp) {
                    Ok(description) => {
                        return Some(FleetCamera {
                            session,
                            machine,
                            description,
                        });
                    }
                    Err(e) => format!("machine {machine}'s SDP for it: {e}"),
                },
            },
        };
        note(why);
        pause(stop);
    }
    None
}

/// The fleet's session, opened again each second (saying why to `note`) until its router
/// answers; None if `stop` comes first.
fn open_until(
    settings: &ZenohSettings,
    stop: &AtomicBool,
    note: impl Fn(String),
) -> Option<fleet_zenoh::Session> {
    while !stop.load(Ordering::SeqCst) {
        match settings.open() {
            Ok(s) => return Some(s),
            Err(e) => note(format!("waiting for the fleet's router: {e}")),
        }
        pause(stop);
    }
    None
}

/// Waits a second, or less where `stop` comes meanwhile.
fn pause(stop: &AtomicBool) {
    for _ in 0..10 {
        if stop.load(Ordering::SeqCst) {
            return;
        }
        std::thread::sleep(ASK_EVERY / 10);
    }
}

/// The `vcr-fleet-depth` thread: the site's depth, which the machine seals to this station
/// while it holds the machine, relayed from the fleet to the world's receiver at `to` (the
/// session opened again each second until its router answers), until `stop`.
pub(crate) fn depth_from_fleet(
    config: &config::Config,
    to: SocketAddr,
    (gate, display, clock): (SharedGate, control::records::Display, wire::MonotonicClock),
    stop: std::sync::Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, crate::SiteViewError> {
    let settings = config.link.zenoh.clone();
    let (machine, station) = match (
        MachineName::new(&settings.machine),
        fleet::StationName::new(&settings.station),
    ) {
        (Ok(m), Ok(s)) => (m, s),
        (Err(e), _) | (_, Err(e)) => return Err(crate::SiteViewError::Refused(e.to_string())),
    };
    std::thread::Builder::new()
        .name("vcr-fleet-depth".into())
        .spawn(move || {
            let mut was_paused = false;
            let note = move |paused: Option<fleet::picture_gate::Paused>| {
                if paused.is_some() != was_paused {
                    was_paused = paused.is_some();
                    match paused {
                        Some(p) => tracing::info!(
                            "the depth paused for the link: its round trip {:.0} ms over a \
                             floor of {:.0} ms",
                            p.round_trip_ms,
                            p.floor_ms
                        ),
                        None => tracing::info!("the depth taken again"),
                    }
                }
            };
            let quiet = |_: String| {};
            let Some(session) = open_until(&settings, &stop, quiet) else {
                return;
            };
            let gate = link_first(gate, display, clock, note);
            match CameraRelay::depth(&session, &machine, &station, to, gate) {
                Ok(_relay) => {
                    while !stop.load(Ordering::SeqCst) {
                        pause(&stop);
                    }
                }
                Err(e) => tracing::warn!("the depth from the fleet: {e}"),
            }
        })
        .map_err(crate::SiteViewError::io("starting the fleet's depth relay"))
}
