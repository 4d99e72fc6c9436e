//! The live view: a Foxglove WebSocket server publishing the recorder's channels as they are
//! written, and, only when the configuration makes Foxglove the operator input, turning the
//! app's Joystick (`sensor_msgs/Joy`) and Teleop (`geometry_msgs/Twist`) panels into operator
//! input for the same safety path as a gamepad.

mod config;
mod error;
pub mod gate;
pub mod playback;
pub mod view;

pub use config::LiveConfig;
pub use control::operator::JoyMapping;
pub use error::LiveError;

use std::sync::Arc;

use foxglove::websocket::{Capability, Client, ClientChannel, ServerListener};
use foxglove::{Context, WebSocketServerHandle};
use serde::Deserialize;

use control::operator::{InputQueue, OperatorInput};

/// Messages queued for one client at most (the rest are dropped, oldest first).
pub const CLIENT_BACKLOG: usize = 256;

/// A running live server and the context its channels live in.
pub struct LiveServer {
    ctx: Arc<Context>,
    handle: Option<WebSocketServerHandle>,
    gate: Option<gate::Gate>,
    runtime: Option<tokio::runtime::Runtime>,
    port: u16,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("port", &self.port)
            .finish_non_exhaustive()
    }
}

impl LiveServer {
    /// Starts serving. `teleop` is where operator input from the app goes; without it client
    /// publishing is not offered and anything published is ignored.
    pub fn start(config: &LiveConfig, teleop: Option<InputQueue>) -> Result<Self, LiveError> {
        Self::start_on(config, teleop, Context::new(), None)
    }

    /// As [`LiveServer::start`], serving the channels of `ctx`, the server named after the
    /// fleet's `machine` where the session drives one (what the app shows of the connection).
    /// Create every channel first: a client that connects while channels are still being added
    /// can be advertised one it then cannot subscribe to.
    pub fn start_on(
        config: &LiveConfig,
        teleop: Option<InputQueue>,
        ctx: Arc<Context>,
        machine: Option<&str>,
    ) -> Result<Self, LiveError> {
        config.validate().map_err(LiveError::Invalid)?;
        let version = env!("CARGO_PKG_VERSION");
        let name = machine.map_or_else(
            || format!("vcrd {version}"),
            |m| format!("vcrd {version}: {m}"),
        );
        let mut server = ctx
            .websocket_server()
            .name(name)
            // A client that reads slowly (or not at all) holds at most this many messages; the
            // oldest go first. A quarter of the SDK's default: bounded memory per client.
            .message_backlog_size(CLIENT_BACKLOG)
            // Clients reach the server only through the gate (client cap, frame limits, and
            // beyond loopback TLS and the token), on the configured address.
            .bind("127.0.0.1", 0);
        if let Some(queue) = teleop {
            server = server
                .capabilities([Capability::ClientPublish])
                .supported_encodings(["json"])
                .listener(Arc::new(Teleop {
                    queue,
                    joy: config.joy.clone(),
                }));
        }
        // One runtime on one worker thread for the server and its gate: every client's
        // allocations come from one thread, so a flood of clients grows one allocator arena,
        // not one per worker (docs/soak.md measured the difference).
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("vcr-live")
            .enable_io()
            .enable_time()
            .build()
            .map_err(LiveError::io("starting the live server's runtime"))?;
        let handle = server
            .tokio_runtime(runtime.handle())
            .start_blocking()
            .map_err(|e| LiveError::Listen {
                host: config.host.clone(),
                port: config.port,
                why: e.to_string(),
            })?;
        let gate = gate::Gate::start(config, handle.port(), runtime.handle())?;
        let port = gate.port();
        Ok(Self {
            ctx,
            handle: Some(handle),
            gate: Some(gate),
            runtime: Some(runtime),
            port,
        })
    }

    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }

    /// The port clients connect to.
    pub fn port(&self) -> u16 {
        self.port
    }

    /// What the gate refused or slowed so far.
    pub fn stats(&self) -> gate::LiveStats {
        self.gate
            .as_ref()
            .map(gate::Gate::stats)
            .unwrap_or_default()
    }

    pub fn client_count(&self) -> usize {
        self.handle
            .as_ref()
            .map_or(0, WebSocketServerHandle::client_count)
    }

    pub fn stop(mut self) {
        if let Some(g) = self.gate.take() {
            g.stop();
        }
        if let Some(h) = self.handle.take() {
            h.stop().wait_blocking();
        }
        if let Some(r) = self.runtime.take() {
            r.shutdown_background();
        }
    }
}

/// Operator input from the app's panels.
struct Teleop {
    queue: InputQueue,
    joy: JoyMapping,
}

#[derive(Deserialize)]
struct PanelJoy {
    #[serde(default)]
    axes: Vec<f64>,
    #[serde(default)]
    buttons: Vec<i64>,
}

#[derive(Deserialize, Default)]
struct Vector {
    #[serde(default)]
    x: f64,
    #[serde(default)]
    y: f64,
    #[serde(default)]
    z: f64,
}

#[derive(Deserialize)]
struct PanelTwist {
    #[serde(default)]
    linear: Vector,
    #[serde(default)]
    angular: Vector,
}

/// Operator input from one message of an app panel; `None` when it is not one we read.
pub fn input_from_panel(
    schema_name: &str,
    payload: &[u8],
    joy: &JoyMapping,
) -> Option<OperatorInput> {
    match schema_name.rsplit('/').next()? {
        "Joy" => {
            let m: PanelJoy = serde_json::from_slice(payload).ok()?;
            Some(joy.input(&m.axes, &m.buttons))
        }
        // Read as ROS's cmd_vel is: world frame, a zero twist releases the deadman, and when
        // the panel stops publishing the stale-input rule stops the machine.
        "Twist" => {
            let m: PanelTwist = serde_json::from_slice(payload).ok()?;
            Some(OperatorInput::from_twist(
                [m.linear.x, m.linear.y, m.linear.z],
                [m.angular.x, m.angular.y, m.angular.z],
            ))
        }
        _ => None,
    }
}

impl ServerListener for Teleop {
    fn on_message_data(&self, _client: Client, channel: &ClientChannel, payload: &[u8]) {
        if channel.encoding != "json" {
            return;
        }
        if let Some(input) = input_from_panel(&channel.schema_name, payload, &self.joy) {
            // The control loop validates it like any other input (NaN or out of range stops).
            let _ = self.queue.send(input);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::operator::Mode;

    #[test]
    fn beyond_loopback_needs_tls_and_a_token() {
        let mut c = LiveConfig {
            host: "0.0.0.0".into(),
            ..LiveConfig::default()
        };
        let e = c.validate().unwrap_err();
        assert!(e.contains("live.tls_cert, live.tls_key, live.token"), "{e}");
        c.tls_cert = "c.pem".into();
        c.tls_key = "k.pem".into();
        c.token = "short".into();
        assert!(c.validate().unwrap_err().contains("16"));
        c.token = "0123456789abcdef".into();
        assert!(c.validate().is_ok());
        for host in ["127.0.0.1", "localhost", "::1"] {
            let c = LiveConfig {
                host: host.into(),
                ..LiveConfig::default()
            };
            assert!(c.validate().is_ok(), "{host}");
        }
    }

    #[test]
    fn panels_map_to_operator_input() {
        let joy = JoyMapping::default();
        let i = input_from_panel(
            "sensor_msgs/Joy",
            br#"{"axes":[0.5,0,0,0,0],"buttons":[0,0,0,0,1]}"#,
            &joy,
        )
        .unwrap();
        assert!(i.deadman && !i.estop);
        assert!((i.rates[0] - 0.15).abs() < 1e-12);
        let i = input_from_panel(
            "geometry_msgs/msg/Twist",
            br#"{"linear":{"x":0.05},"angular":{}}"#,
            &joy,
        )
        .unwrap();
        assert_eq!(i.mode, Mode::Cartesian);
        assert!((i.rates[0] - 0.05).abs() < 1e-12 && i.deadman);
        assert!(input_from_panel("std_msgs/String", b"{}", &joy).is_none());
        assert!(input_from_panel("sensor_msgs/Joy", b"not json", &joy).is_none());
    }
}
