//! The key expressions of the fleet, in one place: a machine's liveliness token and
//! announcement, and its link's three ways — each station's sealed frames to it, its sealed
//! frames back to that station, and its lease's state. Every name in them has been checked
//! (`name`), so that they are canonical key expressions without wildcards.

use crate::name::{MachineName, StationName};

/// Every key of vcr's fleet begins so.
pub const ROOT: &str = "vcr";

/// Every machine's liveliness token.
pub const ALIVE_ALL: &str = "vcr/alive/**";
/// Every machine's announcement.
pub const ANNOUNCEMENT_ALL: &str = "vcr/info/**";

const ALIVE: &str = "vcr/alive/";
const ANNOUNCEMENT: &str = "vcr/info/";
const LINK: &str = "vcr/link/";
const VIDEO: &str = "vcr/video/";
const DEPTH: &str = "vcr/depth/";

/// The token a machine declares while it runs.
pub fn alive(m: &MachineName) -> String {
    format!("{ALIVE}{m}")
}

/// The machine a liveliness token names.
pub fn machine_of_alive(key: &str) -> Option<MachineName> {
    MachineName::new(key.strip_prefix(ALIVE)?).ok()
}

/// The queryable that answers with the machine's announcement.
pub fn announcement(m: &MachineName) -> String {
    format!("{ANNOUNCEMENT}{m}")
}

/// The machine an announcement's key names.
pub fn machine_of_announcement(key: &str) -> Option<MachineName> {
    MachineName::new(key.strip_prefix(ANNOUNCEMENT)?).ok()
}

/// What `station` sends `m`: commands, heartbeats, e-stops, sealed with its key for `m`.
pub fn to_machine(m: &MachineName, station: &StationName) -> String {
    format!("{LINK}{m}/cmd/{station}")
}

/// Every station's frames to `m`: what the machine subscribes to.
pub fn to_machine_all(m: &MachineName) -> String {
    format!("{LINK}{m}/cmd/*")
}

/// The station a frame to `m` came on, from its key.
pub fn station_of(m: &MachineName, key: &str) -> Option<StationName> {
    let station = key.strip_prefix(LINK)?.strip_prefix(m.as_str())?;
    StationName::new(station.strip_prefix("/cmd/")?).ok()
}

/// What `m` sends `station`: telemetry, heartbeats, faults, sealed with that station's key.
pub fn to_station(m: &MachineName, station: &StationName) -> String {
    format!("{LINK}{m}/tel/{station}")
}

/// The machine's word to `station` on its lease: granted, refused and why, lost.
pub fn lease(m: &MachineName, station: &StationName) -> String {
    format!("{LINK}{m}/lease/{station}")
}

/// Camera `camera`'s RTP packets from `m`, as the camera sent them (SRTP where it seals them).
pub fn pictures(m: &MachineName, camera: &str) -> String {
    format!("{VIDEO}{m}/pictures/{camera}")
}

/// What the stations' receivers send camera `camera` of `m` back: RTCP, repair requests.
pub fn picture_feedback(m: &MachineName, camera: &str) -> String {
    format!("{VIDEO}{m}/feedback/{camera}")
}

/// The site's depth (world messages and depth pieces) from `m` to its holder `station`, sealed
/// with that station's key.
pub fn depth(m: &MachineName, station: &StationName) -> String {
    format!("{DEPTH}{m}/to/{station}")
}

/// What `station`'s world receiver sends back on the depth's way (nothing, today: a key of its
/// own so that no other flow is mistaken for it).
pub fn depth_feedback(m: &MachineName, station: &StationName) -> String {
    format!("{DEPTH}{m}/from/{station}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_round_trip_to_their_names() {
        let m = MachineName::new("site-a/exc-3").unwrap();
        let s = StationName::new("centre-1").unwrap();
        assert_eq!(alive(&m), "vcr/alive/site-a/exc-3");
        assert_eq!(machine_of_alive(&alive(&m)), Some(m.clone()));
        assert_eq!(machine_of_announcement(&announcement(&m)), Some(m.clone()));
        assert_eq!(to_machine(&m, &s), "vcr/link/site-a/exc-3/cmd/centre-1");
        assert_eq!(station_of(&m, &to_machine(&m, &s)), Some(s.clone()));
        // Another machine's key, a telemetry key and a wildcard are nobody's station.
        let other = MachineName::new("site-a/exc-30").unwrap();
        assert_eq!(station_of(&m, &to_machine(&other, &s)), None);
        assert_eq!(station_of(&m, &to_station(&m, &s)), None);
        assert_eq!(station_of(&m, &to_machine_all(&m)), None);
        assert_eq!(machine_of_alive("vcr/alive"), None);
        assert_eq!(pictures(&m, "cab"), "vcr/video/site-a/exc-3/pictures/cab");
        assert_eq!(depth(&m, &s), "vcr/depth/site-a/exc-3/to/centre-1");
        assert_eq!(
            picture_feedback(&m, "cab"),
            "vcr/video/site-a/exc-3/feedback/cab"
        );
    }
}
