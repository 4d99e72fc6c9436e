//! `[live]` in the daemon's configuration: where the server listens, what it needs beyond
//! loopback, and how the app's Joystick panel maps to the sticks.

use std::net::IpAddr;

use serde::{Deserialize, Serialize};

/// `[live]` in the daemon's configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveConfig {
    pub enabled: bool,
    pub host: String,
    pub port: u16,
    /// TLS certificate and key (PEM) and the access token: all three are required to listen
    /// beyond loopback.
    pub tls_cert: String,
    pub tls_key: String,
    pub token: String,
    /// Rendered predictive display frames per second on `/predictive_display/compressed`
    /// (0: off).
    pub image_hz: f64,
    /// Clients connected at once at most; more are refused (HTTP 503).
    pub max_clients: usize,
    pub joy: control::operator::JoyMapping,
}

impl Default for LiveConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            host: "127.0.0.1".into(),
            port: 8765,
            tls_cert: String::new(),
            tls_key: String::new(),
            token: String::new(),
            image_hz: 0.0,
            max_clients: 8,
            joy: control::operator::JoyMapping::default(),
        }
    }
}

/// Whether `host` names this machine only.
pub(crate) fn is_loopback(host: &str) -> bool {
    host == "localhost" || host.parse::<IpAddr>().is_ok_and(|a| a.is_loopback())
}

impl LiveConfig {
    /// Refuses, before anything starts, a server that would expose the machine unprotected.
    pub fn validate(&self) -> Result<(), String> {
        self.joy.validate("live.joy")?;
        if !(self.image_hz.is_finite() && (0.0..=30.0).contains(&self.image_hz)) {
            return Err(format!(
                "live.image_hz {} must be within [0, 30]",
                self.image_hz
            ));
        }
        if !(1..=256).contains(&self.max_clients) {
            return Err(format!(
                "live.max_clients {} must be within [1, 256]",
                self.max_clients
            ));
        }
        if !self.enabled || is_loopback(&self.host) {
            return Ok(());
        }
        let missing: Vec<&str> = [
            ("live.tls_cert", &self.tls_cert),
            ("live.tls_key", &self.tls_key),
            ("live.token", &self.token),
        ]
        .into_iter()
        .filter(|(_, v)| v.is_empty())
        .map(|(k, _)| k)
        .collect();
        if !missing.is_empty() {
            return Err(format!(
                "live.host `{}` is beyond loopback, which needs TLS and a token: set {}",
                self.host,
                missing.join(", ")
            ));
        }
        if self.token.len() < 16 {
            return Err("live.token must be at least 16 characters".into());
        }
        Ok(())
    }
}
