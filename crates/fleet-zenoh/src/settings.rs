//! The Zenoh session as vcr's configuration states it: the mode, the endpoints to connect to
//! and listen on, and TLS (mutual where asked). Each mistake is named in one line before a
//! session is opened: a malformed endpoint, a TLS file that is missing, TLS asked of an
//! endpoint that is not `tls/`.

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
    fn word(self) -> &'static str {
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

/// A session that could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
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
    #[error("zenoh: {0}")]
    Zenoh(String),
}

fn zerr(e: impl std::fmt::Display) -> SessionError {
    SessionError::Zenoh(plain(&e.to_string()))
}

/// A Zenoh error's words without the source locations it appends (` at path/file.rs:447.`).
pub(crate) fn plain(e: &str) -> String {
    let mut out = String::new();
    let mut rest = e;
    while let Some(i) = rest.find(" at ") {
        out.push_str(&rest[..i]);
        let tail = &rest[i + 4..];
        let location = tail.split_whitespace().next().unwrap_or_default();
        if location.contains(".rs:") {
            rest = &tail[location.len()..];
        } else {
            out.push_str(" at ");
            rest = tail;
        }
    }
    out.push_str(rest);
    out.trim().trim_end_matches('!').trim().to_owned()
}

impl ZenohSettings {
    /// Checks every endpoint and TLS file, naming the first that is wrong.
    pub fn check(&self) -> Result<(), SessionError> {
        for e in self.connect.iter().chain(&self.listen) {
            let endpoint: zenoh::config::EndPoint =
                e.parse()
                    .map_err(|why: zenoh::Error| SessionError::Endpoint {
                        endpoint: e.clone(),
                        why: why.to_string(),
                    })?;
            let protocol = endpoint.protocol();
            if !matches!(protocol.as_str(), "tcp" | "tls") {
                return Err(SessionError::Endpoint {
                    endpoint: e.clone(),
                    why: format!(
                        "protocol `{}` is not built in: use `tcp/` or `tls/`",
                        protocol.as_str()
                    ),
                });
            }
            let address = endpoint.address();
            let port = address
                .as_str()
                .rsplit_once(':')
                .map(|(_, p)| p.parse::<u16>());
            if !matches!(port, Some(Ok(p)) if p != 0) {
                return Err(SessionError::Endpoint {
                    endpoint: e.clone(),
                    why: format!("`{}` is not host:port", address.as_str()),
                });
            }
            if protocol.as_str() == "tls" && self.tls.is_none() {
                return Err(SessionError::TlsMissing(e.clone()));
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
                std::fs::metadata(path).map_err(|e| SessionError::TlsFile {
                    what,
                    path: path.clone(),
                    why: e.to_string(),
                })?;
            }
        }
        Ok(())
    }

    /// Zenoh's own configuration for these settings. An unreachable endpoint does not fail a
    /// peer's session: it keeps trying in the background, and the link's watchdog says what an
    /// operator must know (a client cannot start without its router: Zenoh's own rule).
    pub fn zenoh_config(&self) -> Result<zenoh::Config, SessionError> {
        self.check()?;
        let mut c = zenoh::Config::default();
        let json = |v: &serde_json::Value| v.to_string();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value).map_err(zerr)
        };
        set(&mut c, "mode", json(&self.mode.word().into()))?;
        set(
            &mut c,
            "connect/endpoints",
            json(&self.connect.clone().into()),
        )?;
        set(
            &mut c,
            "listen/endpoints",
            json(&self.listen.clone().into()),
        )?;
        set(&mut c, "connect/exit_on_failure", "false".into())?;
        set(
            &mut c,
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        if let Some(tls) = &self.tls {
            let path = |p: &PathBuf| json(&p.display().to_string().into());
            set(
                &mut c,
                "transport/link/tls/root_ca_certificate",
                path(&tls.root_ca),
            )?;
            set(
                &mut c,
                "transport/link/tls/enable_mtls",
                tls.mutual.to_string(),
            )?;
            if let Some(cert) = &tls.certificate {
                set(&mut c, "transport/link/tls/listen_certificate", path(cert))?;
                set(&mut c, "transport/link/tls/connect_certificate", path(cert))?;
            }
            if let Some(key) = &tls.private_key {
                set(&mut c, "transport/link/tls/listen_private_key", path(key))?;
                set(&mut c, "transport/link/tls/connect_private_key", path(key))?;
            }
        }
        Ok(c)
    }

    /// Opens a session with these settings.
    pub fn open(&self) -> Result<zenoh::Session, SessionError> {
        use zenoh::Wait as _;
        let config = self.zenoh_config()?;
        zenoh::open(config).wait().map_err(zerr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_wrong_setting_is_named() {
        let bad = ZenohSettings {
            connect: vec!["tcp/127.0.0.1".into()],
            ..ZenohSettings::default()
        };
        assert!(
            bad.check()
                .unwrap_err()
                .to_string()
                .contains("tcp/127.0.0.1")
        );
        let quic = ZenohSettings {
            listen: vec!["quic/127.0.0.1:7447".into()],
            ..ZenohSettings::default()
        };
        assert!(quic.check().unwrap_err().to_string().contains("`quic`"));
        let tls = ZenohSettings {
            connect: vec!["tls/centre.example:7447".into()],
            ..ZenohSettings::default()
        };
        assert!(matches!(tls.check(), Err(SessionError::TlsMissing(_))));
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

    #[test]
    fn zenohs_source_locations_are_left_out() {
        let e = "Unable to connect to any of [Single(tcp/127.0.0.1:7447)]!  at \
                 /root/.cargo/registry/src/zenoh-1.10.2/src/net/runtime/orchestrator.rs:447.";
        assert_eq!(
            plain(e),
            "Unable to connect to any of [Single(tcp/127.0.0.1:7447)]"
        );
        assert_eq!(plain("no router at all"), "no router at all");
    }

    #[test]
    fn settings_become_zenohs_configuration() {
        let s = ZenohSettings {
            mode: ZenohMode::Client,
            connect: vec!["tcp/127.0.0.1:7447".into()],
            ..ZenohSettings::default()
        };
        let c = s.zenoh_config().unwrap();
        let text = format!("{c}");
        assert!(
            text.contains("client") && text.contains("tcp/127.0.0.1:7447"),
            "{text}"
        );
    }
}
