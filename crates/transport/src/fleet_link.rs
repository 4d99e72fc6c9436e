//! The link over the fleet's Zenoh session (`fleet-zenoh`), opened from its settings like any
//! other transport: a station's end with its key for the machine, or a machine's end with
//! the key of each station that may take it, read from their files.

use fleet::{CameraAnnouncement, MachineAnnouncement, MachineName, StationName};
use fleet_zenoh::{Connecting, MachineEnd, StationEnd, ZenohSettings};
use wire::auth::{Direction, Key, LinkAuth};
use wire::transport::{LinkError, Transport};

use crate::link_auth;

/// Which end of a machine's link this is.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ZenohEnd {
    /// An operator station's, driving `settings.machine` as `settings.station`.
    Station,
    /// The machine's own, announcing its robot description and holding its lease for
    /// `lease_ms` past the holder's last frame where the settings name no other.
    Machine {
        description_name: String,
        description_hash: String,
        lease_ms: u64,
    },
}

fn refused(settings: &ZenohSettings, why: impl std::fmt::Display) -> LinkError {
    LinkError::Open {
        device: format!("zenoh {}", settings.machine),
        why: why.to_string(),
    }
}

/// Opens `end` of the machine's link over a session with `settings`: a station's with the
/// authentication `open` built from its key (it sends uplink), a machine's with none (it reads
/// each station's key itself).
pub fn open(
    settings: &ZenohSettings,
    end: &ZenohEnd,
    auth: Option<LinkAuth>,
) -> Result<Box<dyn Transport>, LinkError> {
    let err = |why: &dyn std::fmt::Display| refused(settings, why);
    let machine = MachineName::new(&settings.machine).map_err(|e| err(&e))?;
    Ok(match end {
        ZenohEnd::Station => {
            let station = StationName::new(&settings.station).map_err(|e| err(&e))?;
            let Some(auth) = auth else {
                return Err(err(
                    &"a Zenoh link needs this station's key for the machine \
                                 (`[link] key_file`)",
                ));
            };
            let end = Connecting::open(settings, move |session| {
                StationEnd::open(session, machine, station, auth)
            });
            Box::new(end.map_err(|e| err(&e))?)
        }
        ZenohEnd::Machine {
            description_name,
            description_hash,
            lease_ms,
        } => {
            if auth.is_some() {
                return Err(err(
                    &"a machine on Zenoh takes each station's own key from its \
                                 `[[stations]]`, not one link key",
                ));
            }
            let stations = station_keys(settings)?;
            let mut announcement =
                MachineAnnouncement::starting(machine, description_name, description_hash);
            announcement.cameras = camera_sdps(settings)?;
            let sockets = camera_sockets(settings, &announcement.cameras)?;
            let depth = depth_way(settings)?;
            let lease = std::time::Duration::from_millis(settings.lease_ms.unwrap_or(*lease_ms));
            let end = Connecting::open(settings, move |session| {
                let end =
                    MachineEnd::open(session, announcement, stations, lease)?.carrying(sockets)?;
                match depth {
                    Some((socket, sealers)) => end.carrying_depth(socket, sealers),
                    None => Ok(end),
                }
            });
            Box::new(end.map_err(|e| err(&e))?)
        }
    })
}

/// Each camera's SDP, read from the file the settings name; a file that is not SDP is named.
fn camera_sdps(settings: &ZenohSettings) -> Result<Vec<CameraAnnouncement>, LinkError> {
    settings
        .cameras
        .iter()
        .map(|c| {
            let file = c.sdp_file.display();
            let sdp = std::fs::read_to_string(&c.sdp_file)
                .map_err(|e| refused(settings, format!("camera `{}`'s SDP {file}: {e}", c.name)))?;
            if !sdp.trim_start().starts_with("v=0") {
                let why = format!("camera `{}`'s SDP {file} does not begin `v=0`", c.name);
                return Err(refused(settings, why));
            }
            Ok(CameraAnnouncement {
                name: c.name.clone(),
                sdp,
            })
        })
        .collect()
}

/// Each camera's socket where its SDP says it sends (on this machine), whose datagrams the
/// machine relays onto the fleet; a camera whose SDP names no address here is named.
fn camera_sockets(
    settings: &ZenohSettings,
    cameras: &[CameraAnnouncement],
) -> Result<Vec<(String, std::net::UdpSocket)>, LinkError> {
    cameras
        .iter()
        .map(|c| {
            let why = |e: &dyn std::fmt::Display| {
                refused(settings, format!("camera `{}`'s SDP: {e}", c.name))
            };
            fleet::name::check_camera(&c.name).map_err(|e| why(&e))?;
            let at = c.destination().map_err(|e| why(&e))?;
            let socket = std::net::UdpSocket::bind(at).map_err(|e| {
                why(&format!(
                    "receiving its stream at {at} (the address it sends to must be this \
                     machine's): {e}"
                ))
            })?;
            Ok((c.name.clone(), socket))
        })
        .collect()
}

/// The socket the site's depth sender sends to, where the settings name one, and each
/// station's sealer for the depth.
fn depth_way(settings: &ZenohSettings) -> Result<Option<DepthWay>, LinkError> {
    let Some(at) = &settings.depth else {
        return Ok(None);
    };
    let why = |e: &dyn std::fmt::Display| refused(settings, format!("depth = {at:?}: {e}"));
    let addr: std::net::SocketAddr = at.parse().map_err(|e| why(&e))?;
    let socket = std::net::UdpSocket::bind(addr).map_err(|e| why(&e))?;
    let mut sealers = Vec::new();
    for (name, key) in station_key_files(settings)? {
        let sealer =
            wire::auth::Sealer::starting_now(&key, Direction::Depth).map_err(|e| why(&e))?;
        sealers.push((name, sealer));
    }
    Ok(Some((socket, sealers)))
}

/// The depth's socket and each station's sealer for it.
type DepthWay = (std::net::UdpSocket, Vec<(StationName, wire::auth::Sealer)>);

/// Each station's name and its key, read from the file the settings name.
fn station_keys(settings: &ZenohSettings) -> Result<Vec<(StationName, LinkAuth)>, LinkError> {
    if settings.stations.is_empty() {
        return Err(refused(
            settings,
            "no station may take this machine: list each in `[[stations]]` with its key_file",
        ));
    }
    station_key_files(settings)?
        .into_iter()
        .map(|(name, key)| {
            let auth = link_auth(&key, Direction::Downlink).map_err(|e| refused(settings, e))?;
            Ok((name, auth))
        })
        .collect()
}

/// Each station's name and the key its file holds.
fn station_key_files(settings: &ZenohSettings) -> Result<Vec<(StationName, Key)>, LinkError> {
    let mut out = Vec::new();
    for s in &settings.stations {
        let name = StationName::new(&s.name).map_err(|e| refused(settings, e))?;
        let file = s.key_file.display();
        let bytes = std::fs::read(&s.key_file)
            .map_err(|e| refused(settings, format!("station `{name}`'s key {file}: {e}")))?;
        let key = Key::parse(&bytes)
            .map_err(|e| refused(settings, format!("station `{name}`'s key {file}: {e}")))?;
        out.push((name, key));
    }
    Ok(out)
}
