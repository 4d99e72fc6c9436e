//! Where the daemon's state goes besides the machine: the Foxglove live server, the recorder
//! (MCAP) and the rendered display channel, started together and finished together.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::mpsc::SyncSender;
use std::sync::{Arc, Mutex};

use control::operator::OperatorInput;
use control::records::{Latest, RecordSender};
use kinematics::Robot;
use wire::MonotonicClock;

use crate::config::{Config, InputKind};

/// The running live server, recorder and view thread, each where the configuration asks.
#[derive(Debug)]
pub struct Outputs {
    live: Option<live::LiveServer>,
    recorder: Option<record::Recorder>,
    view: Option<live::view::View>,
}

impl Outputs {
    /// Starts what the configuration enables. With Foxglove as the operator input, the live
    /// server's panels send to `inputs`.
    pub fn start(
        config: &Config,
        robot: &Robot,
        inputs: &SyncSender<(u64, OperatorInput)>,
        clock: MonotonicClock,
    ) -> anyhow::Result<Self> {
        // The recorder first, so that the live server starts once every channel exists (a
        // client connecting while channels are still being added can be advertised one it
        // cannot subscribe to). A live configuration that cannot work was refused before
        // this, by `Config::validate`.
        let latest: Latest = Arc::new(Mutex::new(None));
        let recorder = if config.record.enabled || config.live.enabled {
            Some(start_recorder(config, robot, &latest)?)
        } else {
            None
        };
        let live = if let (true, Some(r)) = (config.live.enabled, &recorder) {
            let teleop =
                (config.input.kind == InputKind::Foxglove).then(|| (inputs.clone(), clock));
            let l = live::LiveServer::start_on(&config.live, teleop, r.context().clone())?;
            let scheme = if config.live.tls_cert.is_empty() {
                "ws"
            } else {
                "wss"
            };
            let _ = writeln!(
                std::io::stderr().lock(),
                "live view: {scheme}://{}:{} (Foxglove: Open connection, Foxglove WebSocket)",
                config.live.host,
                l.port()
            );
            Some(l)
        } else {
            None
        };
        let view = match &recorder {
            Some(r) if config.live.image_hz > 0.0 => Some(live::view::View::start(
                robot.clone(),
                config.live.image_hz,
                latest,
                r.sender.clone(),
            )?),
            _ => None,
        };
        Ok(Self {
            live,
            recorder,
            view,
        })
    }

    /// The producers' end of the recorder's queue (a disabled one when nothing records).
    pub fn sender(&self) -> RecordSender {
        self.recorder
            .as_ref()
            .map_or_else(RecordSender::disabled, |r| r.sender.clone())
    }

    /// Stops the view, finishes the recording and stops the live server: the recording's
    /// summary, and the live port with what its gate refused or slowed.
    pub fn finish(
        self,
    ) -> (
        Option<record::RecorderSummary>,
        Option<(u16, live::gate::LiveStats)>,
    ) {
        if let Some(v) = self.view {
            v.stop();
        }
        let recording = self.recorder.map(record::Recorder::finish);
        let live = self.live.map(|l| {
            let (p, s) = (l.port(), l.stats());
            l.stop();
            (p, s)
        });
        (recording, live)
    }
}

fn start_recorder(
    config: &Config,
    robot: &Robot,
    latest: &Latest,
) -> anyhow::Result<record::Recorder> {
    let epoch_ns = record::unix_now_ns();
    let path = config.record.enabled.then(|| {
        if config.record.path.is_empty() {
            record::default_path(std::path::Path::new(&config.record.dir), epoch_ns)
        } else {
            PathBuf::from(&config.record.path)
        }
    });
    let options = record::RecorderOptions {
        path: path.clone(),
        queue_len: config.record.queue_len,
        flush_interval_s: config.record.flush_interval_s,
        urdf: kinematics::urdf::robot_urdf_string(robot)
            .map_err(|e| anyhow::anyhow!("writing the URDF: {e}"))?,
        config_toml: toml::to_string(config).unwrap_or_default(),
        robot_toml: toml::to_string(robot.description()).unwrap_or_default(),
        epoch_ns,
        latest: (config.live.image_hz > 0.0).then(|| latest.clone()),
    };
    let r = record::Recorder::start(robot.clone(), options)?;
    if let Some(p) = &path {
        let _ = writeln!(std::io::stderr().lock(), "recording to {}", p.display());
    }
    Ok(r)
}
