//! What a machine announces of itself — what an operator needs before taking it: its
//! description's name and hash, its cameras with their SDP, its state, who holds it, how old
//! its latest telemetry is — and the fleet's listing, a row a machine, built from the
//! announcements and liveliness tokens a station sees.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};
use wire::protocol::{Telemetry, fault_flags, status_flags};

use crate::name::{MachineName, StationName};

/// A machine's state, from its latest telemetry.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MachineState {
    /// No telemetry yet: its sensors have not all spoken.
    Starting,
    /// Valves closed, waiting for a holder's enabled commands.
    Holding,
    /// Moving under its holder's commands.
    Enabled,
    /// Its commands stopped coming: holding by its watchdog.
    Watchdog,
    /// A latched e-stop.
    EStop,
    /// A sensor, pressure, command or bus fault.
    Fault,
}

impl MachineState {
    pub fn of(t: &Telemetry) -> Self {
        if t.status & status_flags::ESTOP_LATCHED != 0 {
            Self::EStop
        } else if t.faults & (fault_flags::SENSOR | fault_flags::OVERPRESSURE | fault_flags::NODE)
            != 0
        {
            Self::Fault
        } else if t.status & status_flags::WATCHDOG_TRIPPED != 0 {
            Self::Watchdog
        } else if t.status & status_flags::ENABLED != 0 {
            Self::Enabled
        } else {
            Self::Holding
        }
    }

    pub fn words(self) -> &'static str {
        match self {
            Self::Starting => "starting",
            Self::Holding => "holding",
            Self::Enabled => "enabled",
            Self::Watchdog => "watchdog",
            Self::EStop => "e-stop",
            Self::Fault => "fault",
        }
    }
}

/// One of the machine's cameras: its name and the SDP a player opens it with.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct CameraAnnouncement {
    pub name: String,
    pub sdp: String,
}

impl CameraAnnouncement {
    /// Where the camera sends its stream, as its SDP says (the session's `c=` address and its
    /// video's `m=` port): on the machine, the socket whose datagrams go out on the fleet.
    pub fn destination(&self) -> Result<std::net::SocketAddr, String> {
        let mut address = None;
        let mut port = None;
        for line in self.sdp.lines().map(str::trim) {
            if let Some(c) = line.strip_prefix("c=IN ")
                && address.is_none()
            {
                let host = c.split_whitespace().nth(1).unwrap_or_default();
                // A multicast address's TTL and count follow a slash.
                let host = host.split('/').next().unwrap_or_default();
                address = Some(host.parse::<std::net::IpAddr>().map_err(|_| {
                    format!("its `c=` line's address `{host}` is not an IP address")
                })?);
            } else if let Some(m) = line.strip_prefix("m=video ")
                && port.is_none()
            {
                let p = m.split_whitespace().next().unwrap_or_default();
                port = Some(
                    p.parse::<u16>()
                        .ok()
                        .filter(|&p| p != 0)
                        .ok_or_else(|| format!("its `m=video` port `{p}` is not a port"))?,
                );
            }
        }
        match (address, port) {
            (Some(a), Some(p)) => Ok((a, p).into()),
            (None, _) => Err("it has no `c=IN IP4` (or `IP6`) line".into()),
            (_, None) => Err("it has no `m=video` line".into()),
        }
    }
}

/// What a machine answers on its announcement's queryable.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MachineAnnouncement {
    pub machine: MachineName,
    /// The robot description's name and its content's hash, so that a station drives it with
    /// the model of this machine and no other.
    pub description_name: String,
    pub description_hash: String,
    pub cameras: Vec<CameraAnnouncement>,
    pub state: MachineState,
    pub holder: Option<StationName>,
    /// How long ago, by the machine's clock, it last sent telemetry; `None` before any.
    pub telemetry_age_ms: Option<u64>,
}

/// A robot description's hash as announced: SHA-256 of its bytes, the first 16 in hex, so that
/// a station tells a machine whose description differs from the one it holds.
pub fn description_hash(bytes: &[u8]) -> String {
    let digest = ring::digest::digest(&ring::digest::SHA256, bytes);
    digest.as_ref()[..16]
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

impl MachineAnnouncement {
    /// A machine's announcement before its first telemetry: its description, no cameras, no
    /// holder.
    pub fn starting(machine: MachineName, description_name: &str, description_hash: &str) -> Self {
        Self {
            machine,
            description_name: description_name.to_owned(),
            description_hash: description_hash.to_owned(),
            cameras: Vec::new(),
            state: MachineState::Starting,
            holder: None,
            telemetry_age_ms: None,
        }
    }

    /// Nobody holds it and it stands still, its valves closed: a station may take it.
    pub fn is_free(&self) -> bool {
        self.holder.is_none()
            && matches!(self.state, MachineState::Holding | MachineState::Watchdog)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_default()
    }
}

/// One row of the fleet's listing.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FleetEntry {
    pub machine: MachineName,
    /// Its liveliness token is declared: the machine runs and reaches the fleet.
    pub alive: bool,
    /// What it answered; `None` where it did not answer in time.
    pub announcement: Option<MachineAnnouncement>,
    /// The time its announcement took to come back: the network's round trip to it.
    pub round_trip_ms: Option<f64>,
}

/// The fleet's listing from the machines whose tokens are alive and the announcements that
/// came back: one row a machine, by name; an announcement without a token is a machine gone.
pub fn listing(alive: &[MachineName], answers: Vec<(MachineAnnouncement, f64)>) -> Vec<FleetEntry> {
    let mut rows: Vec<FleetEntry> = alive
        .iter()
        .map(|m| FleetEntry {
            machine: m.clone(),
            alive: true,
            announcement: None,
            round_trip_ms: None,
        })
        .collect();
    for (a, rtt_ms) in answers {
        match rows.iter_mut().find(|r| r.machine == a.machine) {
            Some(row) => {
                row.announcement = Some(a);
                row.round_trip_ms = Some(rtt_ms);
            }
            None => rows.push(FleetEntry {
                machine: a.machine.clone(),
                alive: false,
                announcement: Some(a),
                round_trip_ms: Some(rtt_ms),
            }),
        }
    }
    rows.sort_by(|a, b| a.machine.cmp(&b.machine));
    rows
}

/// The listing's columns: machine, site, state, holder, link delay (half the announcement's
/// round trip) and the age of the machine's latest telemetry.
pub const COLUMNS: [&str; 6] = ["MACHINE", "SITE", "STATE", "HOLDER", "DELAY", "TELEMETRY"];

/// A machine's state in the listing's words: its announced state; `free` where nobody holds
/// it and it stands still (its watchdog holds a machine nobody drives: that is its rest); or
/// `gone` (its token is not declared) or `silent` (it did not answer).
pub fn state_words(r: &FleetEntry) -> &'static str {
    match (r.alive, &r.announcement) {
        (false, _) => "gone",
        (true, None) => "silent",
        (true, Some(a)) if a.is_free() => "free",
        (true, Some(a)) => a.state.words(),
    }
}

/// One row's cells, in [`COLUMNS`]' order.
pub fn cells(r: &FleetEntry) -> [String; 6] {
    let a = r.announcement.as_ref();
    let holder = a
        .and_then(|a| a.holder.as_ref())
        .map_or("-".to_owned(), |h| h.to_string());
    let delay = r
        .round_trip_ms
        .map_or("-".to_owned(), |t| format!("{:.0} ms", t / 2.0));
    let age = a
        .and_then(|a| a.telemetry_age_ms)
        .map_or("-".to_owned(), |t| format!("{t} ms ago"));
    [
        r.machine.to_string(),
        r.machine.site().to_owned(),
        state_words(r).to_owned(),
        holder,
        delay,
        age,
    ]
}

/// The listing as a table for a terminal, in [`COLUMNS`].
pub fn table(rows: &[FleetEntry]) -> String {
    let mut table = vec![COLUMNS.map(str::to_owned)];
    table.extend(rows.iter().map(cells));
    let widths: Vec<usize> = (0..COLUMNS.len())
        .map(|c| table.iter().map(|r| r[c].len()).max().unwrap_or(0))
        .collect();
    let mut out = String::new();
    for r in &table {
        for (c, cell) in r.iter().enumerate() {
            let _ = write!(out, "{cell:<w$}  ", w = widths[c]);
        }
        out.truncate(out.trim_end().len());
        out.push('\n');
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cameras_destination_is_its_sdps_address_and_video_port() {
        let camera = |sdp: &str| CameraAnnouncement {
            name: "cab".into(),
            sdp: sdp.into(),
        };
        let sdp = "v=0\r\no=- 0 0 IN IP4 10.0.0.9\r\ns=cab\r\nc=IN IP4 127.0.0.1\r\n\
                   t=0 0\r\nm=audio 5000 RTP/AVP 0\r\nm=video 5004 RTP/AVP 96\r\n";
        assert_eq!(
            camera(sdp).destination(),
            Ok("127.0.0.1:5004".parse().unwrap())
        );
        let six = "v=0\r\nc=IN IP6 ::1\r\nm=video 6000 RTP/AVP 96\r\n";
        assert_eq!(camera(six).destination(), Ok("[::1]:6000".parse().unwrap()));
        let multicast = "v=0\r\nc=IN IP4 239.0.0.1/127\r\nm=video 6000 RTP/AVP 96\r\n";
        assert_eq!(
            camera(multicast).destination(),
            Ok("239.0.0.1:6000".parse().unwrap())
        );
        for (bad, said) in [
            ("v=0\r\nm=video 5004 RTP/AVP 96\r\n", "no `c=IN"),
            ("v=0\r\nc=IN IP4 127.0.0.1\r\n", "no `m=video`"),
            (
                "v=0\r\nc=IN IP4 cab.local\r\nm=video 5004 RTP/AVP 96\r\n",
                "`cab.local`",
            ),
            (
                "v=0\r\nc=IN IP4 127.0.0.1\r\nm=video 0 RTP/AVP 96\r\n",
                "port `0`",
            ),
        ] {
            let e = camera(bad).destination().unwrap_err();
            assert!(e.contains(said), "{bad}: {e}");
        }
    }

    fn announced(name: &str, holder: Option<&str>) -> MachineAnnouncement {
        MachineAnnouncement {
            machine: MachineName::new(name).unwrap(),
            description_name: "vcr-excavator".into(),
            description_hash: "00ff".into(),
            cameras: vec![],
            state: MachineState::Holding,
            holder: holder.map(|h| StationName::new(h).unwrap()),
            telemetry_age_ms: Some(12),
        }
    }

    #[test]
    fn the_state_follows_the_telemetrys_flags() {
        let mut t = Telemetry::default();
        assert_eq!(MachineState::of(&t), MachineState::Holding);
        t.status = status_flags::ENABLED;
        assert_eq!(MachineState::of(&t), MachineState::Enabled);
        t.status |= status_flags::WATCHDOG_TRIPPED;
        assert_eq!(MachineState::of(&t), MachineState::Watchdog);
        t.faults = fault_flags::NODE;
        assert_eq!(MachineState::of(&t), MachineState::Fault);
        t.status |= status_flags::ESTOP_LATCHED;
        assert_eq!(MachineState::of(&t), MachineState::EStop);
    }

    #[test]
    fn the_listing_joins_tokens_and_answers() {
        let alive = [
            MachineName::new("site-b/exc-1").unwrap(),
            MachineName::new("site-a/exc-3").unwrap(),
        ];
        let rows = listing(
            &alive,
            vec![
                (announced("site-a/exc-3", Some("centre-1")), 80.0),
                (announced("site-c/old", None), 30.0),
            ],
        );
        let names: Vec<_> = rows.iter().map(|r| r.machine.as_str()).collect();
        assert_eq!(names, ["site-a/exc-3", "site-b/exc-1", "site-c/old"]);
        let t = table(&rows);
        let lines: Vec<_> = t.lines().collect();
        assert!(lines[0].starts_with("MACHINE"), "{t}");
        assert!(
            lines[1].contains("site-a ")
                && lines[1].contains("holding")
                && lines[1].contains("centre-1")
                && lines[1].contains("40 ms")
                && lines[1].contains("12 ms ago"),
            "{t}"
        );
        assert!(lines[2].contains("silent"), "{t}");
        assert!(lines[3].contains("gone"), "{t}");
    }

    #[test]
    fn an_announcement_survives_json() {
        let a = announced("site-a/exc-3", Some("centre-1"));
        let back: MachineAnnouncement = serde_json::from_str(&a.to_json()).unwrap();
        assert_eq!(back, a);
    }
}
