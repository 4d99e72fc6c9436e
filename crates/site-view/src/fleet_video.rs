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
    let mut session = None;
    while !stop.load(Ordering::SeqCst) {
        let why = match &session {
            None => match settings.open() {
                Ok(s) => {
                    session = Some(s);
                    continue;
                }
                Err(e) => format!("waiting for the fleet's router: {e}"),
            },
            Some(s) => match fleet_zenoh::survey::announcement_of(s, &machine, ASK_EVERY) {
                None => format!("waiting for machine {machine}'s announcement"),
                Some(a) => match a.cameras.iter().find(|c| c.name == camera) {
                    None => format!("machine {machine} announces no camera of this name"),
                    Some(c) => match StreamDescription::parse(&c.sdp) {
                        Ok(description) => {
                            return session.map(|session| FleetCamera {
                                session,
                                machine,
                                description,
                            });
                        }
                        Err(e) => format!("machine {machine}'s SDP for it: {e}"),
                    },
                },
            },
        };
        note(why);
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
