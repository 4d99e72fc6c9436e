//! How one end joins the fleet, as vcr's configuration states it: the machine and station
//! names, the stations that may take a machine with their key files, the machine's cameras,
//! the lease, and the session — mode, endpoints to connect to and listen on, TLS (mutual
//! where asked). Plain data, checked here line by line before any session is opened (which
//! `fleet-zenoh` does): a malformed endpoint, a protocol that is not built in, a TLS file that
//! is missing, TLS asked of an endpoint without `[tls]`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// What a session is in Zenoh's graph.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// A peer that also speaks to routers: what a machine or a station is by default.
    #[default]
    Peer,
    /// A client of one router, which carries everything for it.
    Client,
    /// A router (the site's or the centre's, in tests run in process).
    Router,
}

impl ZenohMode {
    /// Its word in Zenoh's configuration.
    pub fn word(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// TLS for `tls/` endpoints: the certificate authority every end trusts, and this end's own
/// certificate and key (needed to listen, and to connect where the router asks mutual TLS).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohTls {
    pub root_ca: PathBuf,
    #[serde(default)]
    pub certificate: Option<PathBuf>,
    #[serde(default)]
    pub private_key: Option<PathBuf>,
    /// Both ends show certificates the authority signed.
    #[serde(default)]
    pub mutual: bool,
}

/// A station a machine may be taken by, and the file of that station's own key for it.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationKeyFile {
    pub name: String,
    pub key_file: PathBuf,
}

/// One of a machine's cameras as its announcement lists it: its name and the SDP file a player
/// opens its stream with (the IP camera's or encoder's own).
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSdpFile {
    pub name: String,
    pub sdp_file: PathBuf,
}

/// How one end joins the fleet: the station's `[link.zenoh]`, or the machine's Zenoh file.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohSettings {
    /// The machine, `site/machine` (`site-a/exc-3`): the one this station drives, or this
    /// machine itself.
    #[serde(default)]
    pub machine: String,
    /// This station's name (a station's end).
    #[serde(default)]
    pub station: String,
    /// The stations that may take this machine, each with its own key (a machine's end).
    #[serde(default)]
    pub stations: Vec<StationKeyFile>,
    /// The machine's cameras, announced with their SDP (a machine's end).
    #[serde(default)]
    pub cameras: Vec<CameraSdpFile>,
    /// Where the site's depth sender (`vcrd depth-site`) sends on this machine, `host:port`: its
    /// world messages and depth relayed to the holder, sealed with the holder's key (a
    /// machine's end; none: no depth).
    #[serde(default)]
    pub depth: Option<String>,
    /// How long the lease outlives its holder's last frame (a machine's end; default: the
    /// machine's watchdog).
    #[serde(default)]
    pub lease_ms: Option<u64>,
    #[serde(default)]
    pub mode: ZenohMode,
    /// Routers or peers to connect to (`tcp/centre.example:7447`, `tls/…`).
    #[serde(default)]
    pub connect: Vec<String>,
    /// Endpoints to listen on.
    #[serde(default)]
    pub listen: Vec<String>,
    /// Find peers on the local network by multicast scouting; off by default, since a fleet's
    /// members are found through its routers.
    #[serde(default)]
    pub multicast_scouting: bool,
    #[serde(default)]
    pub tls: Option<ZenohTls>,
}

/// A setting that is wrong, in one line that names it.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("zenoh endpoint `{endpoint}`: {why}")]
    Endpoint { endpoint: String, why: String },
    #[error("zenoh TLS {what} `{}`: {why}", path.display())]
    TlsFile {
        what: &'static str,
        path: PathBuf,
        why: String,
    },
    #[error("zenoh endpoint `{0}` is TLS, but `[link.zenoh.tls]` names no certificate authority")]
    TlsMissing(String),
}

/// Checks one endpoint, `protocol/host:port` with an optional `?parameters` or `#config`:
/// `tcp` or `tls` (the ones built in), and a port.
fn check_endpoint(e: &str) -> Result<&str, SettingsError> {
    let wrong = |why: String| SettingsError::Endpoint {
        endpoint: e.to_owned(),
        why,
    };
    let (protocol, rest) = e
        .split_once('/')
        .ok_or_else(|| wrong("no protocol: write `tcp/host:port` or `tls/host:port`".into()))?;
    if !matches!(protocol, "tcp" | "tls") {
        return Err(wrong(format!(
            "protocol `{protocol}` is not built in: use `tcp/` or `tls/`"
        )));
    }
    let address = rest.split(['?', '#']).next().unwrap_or_default();
    let port = address
        .rsplit_once(':')
        .map(|(host, p)| (host, p.parse::<u16>()));
    if !matches!(port, Some((host, Ok(p))) if p != 0 && !host.is_empty()) {
        return Err(wrong(format!("`{address}` is not host:port")));
    }
    Ok(protocol)
}

impl ZenohSettings {
    /// Checks every endpoint and TLS file, naming the first that is wrong.
    pub fn check(&self) -> Result<(), SettingsError> {
        for e in self.connect.iter().chain(&self.listen) {
            if check_endpoint(e)? == "tls" && self.tls.is_none() {
                return Err(SettingsError::TlsMissing(e.clone()));
            }
        }
        if let Some(tls) = &self.tls {
            let files = [
                ("certificate authority", Some(&tls.root_ca)),
                ("certificate", tls.certificate.as_ref()),
                ("private key", tls.private_key.as_ref()),
            ];
            for (what, path) in files {
                let Some(path) = path else { continue };
                std::fs::metadata(path).map_err(|e| SettingsError::TlsFile {
                    what,
                    path: path.clone(),
                    why: e.to_string(),
                })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_wrong_setting_is_named() {
        for (endpoint, said) in [
            ("tcp/127.0.0.1", "not host:port"),
            ("tcp/:7447", "not host:port"),
            ("tcp/host:0", "not host:port"),
            ("127.0.0.1:7447", "no protocol"),
            ("quic/127.0.0.1:7447", "`quic`"),
        ] {
            let bad = ZenohSettings {
                connect: vec![endpoint.into()],
                ..ZenohSettings::default()
            };
            let e = bad.check().unwrap_err().to_string();
            assert!(e.contains(endpoint) && e.contains(said), "{endpoint}: {e}");
        }
        let good = ZenohSettings {
            connect: vec![
                "tcp/[::1]:7447".into(),
                "tcp/centre.example.org:7447?iface=eth0".into(),
            ],
            ..ZenohSettings::default()
        };
        assert!(good.check().is_ok());
        let tls = ZenohSettings {
            connect: vec!["tls/centre.example:7447".into()],
            ..ZenohSettings::default()
        };
        assert!(matches!(tls.check(), Err(SettingsError::TlsMissing(_))));
        let missing = ZenohSettings {
            connect: vec!["tls/centre.example:7447".into()],
            tls: Some(ZenohTls {
                root_ca: "/nonexistent/ca.pem".into(),
                ..ZenohTls::default()
            }),
            ..ZenohSettings::default()
        };
        let e = missing.check().unwrap_err().to_string();
        assert!(
            e.contains("certificate authority") && e.contains("/nonexistent/ca.pem"),
            "{e}"
        );
    }
}
