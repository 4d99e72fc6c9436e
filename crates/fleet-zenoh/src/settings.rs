//! The Zenoh session for vcr's settings (`fleet::settings`): Zenoh's own configuration built
//! from them, once they are checked, and the session opened; Zenoh's errors in words, without
//! the source locations it appends.

use fleet::settings::{SettingsError, ZenohSettings};

/// A session that could not be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Settings(#[from] SettingsError),
    #[error("zenoh: {0}")]
    Zenoh(String),
}

/// A Zenoh error as this crate's, in words (`plain`).
pub(crate) fn zerr(e: impl std::fmt::Display) -> SessionError {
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

/// Opens a Zenoh session for vcr's settings.
pub trait OpenSession {
    /// Zenoh's own configuration for these settings, once they are checked.
    fn zenoh_config(&self) -> Result<zenoh::Config, SessionError>;
    fn open(&self) -> Result<zenoh::Session, SessionError>;
}

impl OpenSession for ZenohSettings {
    /// Zenoh's own configuration for these settings. An unreachable endpoint does not fail a
    /// peer's session: it keeps trying in the background, and the link's watchdog says what an
    /// operator must know (a client cannot start without its router: Zenoh's own rule).
    fn zenoh_config(&self) -> Result<zenoh::Config, SessionError> {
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
            let path = |p: &std::path::PathBuf| json(&p.display().to_string().into());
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
    fn open(&self) -> Result<zenoh::Session, SessionError> {
        use zenoh::Wait as _;
        let config = self.zenoh_config()?;
        zenoh::open(config).wait().map_err(zerr)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fleet::settings::ZenohMode;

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
        let bad = ZenohSettings {
            connect: vec!["tcp/127.0.0.1".into()],
            ..ZenohSettings::default()
        };
        assert!(matches!(bad.open(), Err(SessionError::Settings(_))));
    }
}
