//! Where the daemon's state goes besides the machine: the Foxglove live server, the recorder
//! (MCAP), the rendered display channel and the ROS 2 node, started together and finished
//! together.

use std::io::Write as _;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use control::operator::InputQueue;
use control::records::{Latest, RecordSender};
use kinematics::Robot;

use config::{Config, InputKind};

/// The running live server, recorder and view thread, each where the configuration asks.
#[derive(Debug)]
pub struct Outputs {
    live: Option<live::LiveServer>,
    recorder: Option<record::Recorder>,
    view: Option<live::view::LiveView>,
    ros2: Option<ros2::Ros2Node>,
    /// Where the run records, if it does.
    recording_path: Option<PathBuf>,
}

/// What each output reports when it is finished.
#[derive(Debug, Default)]
pub struct Finished {
    pub recording: Option<record::RecorderSummary>,
    /// The live port, with what its gate refused or slowed.
    pub live: Option<(u16, live::gate::LiveStats)>,
    pub ros2: Option<ros2::Ros2Stats>,
}

impl Outputs {
    /// Starts what the configuration enables. With Foxglove as the operator input, the live
    /// server's panels send to `inputs`.
    pub fn start(config: &Config, robot: &Robot, inputs: &InputQueue) -> crate::Result<Self> {
        // The recorder first, so that the live server starts once every channel exists (a
        // client connecting while channels are still being added can be advertised one it
        // cannot subscribe to). A live configuration that cannot work was refused before
        // this, by `Config::validate`.
        let latest: Latest = Arc::new(Mutex::new(None));
        let (recorder, recording_path) = if config.record.enabled || config.live.enabled {
            let (r, path) = start_recorder(config, robot, &latest)?;
            (Some(r), path)
        } else {
            (None, None)
        };
        let live = if let (true, Some(r)) = (config.live.enabled, &recorder) {
            let teleop = (config.input.kind == InputKind::Foxglove).then(|| inputs.clone());
            let machine = config.fleet_machine();
            let ctx = r.context().clone();
            let l = live::LiveServer::start_on(&config.live, teleop, ctx, machine.as_deref())?;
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
            Some(r) if config.live.image_hz > 0.0 => Some(live::view::LiveView::start(
                robot.clone(),
                config.live.image_hz,
                latest,
                r.sender.clone(),
            )?),
            _ => None,
        };
        let ros2 = if config.ros2.enabled {
            Some(start_ros2(config, robot, inputs, recorder.as_ref())?)
        } else {
            None
        };
        Ok(Self {
            live,
            recorder,
            view,
            ros2,
            recording_path,
        })
    }

    /// The file the run records to, if it does.
    pub fn recording_path(&self) -> Option<String> {
        self.recording_path
            .as_ref()
            .map(|p| p.display().to_string())
    }

    /// The live view's clients now and what its gate refused, where it runs.
    pub fn live_stats(&self) -> Option<(usize, live::gate::LiveStats)> {
        self.live.as_ref().map(|l| (l.client_count(), l.stats()))
    }

    /// The producers' end of the recorder's queue (a disabled one when nothing records).
    pub fn sender(&self) -> RecordSender {
        let s = self
            .recorder
            .as_ref()
            .map_or_else(RecordSender::disabled, |r| r.sender.clone());
        match &self.ros2 {
            Some(node) => s.with_tap(node.tap()),
            None => s,
        }
    }

    /// Stops the view and the ROS node, finishes the recording and stops the live server.
    pub fn finish(self) -> Finished {
        if let Some(v) = self.view {
            v.stop();
        }
        let ros2 = self.ros2.map(ros2::Ros2Node::stop);
        let recording = self.recorder.map(record::Recorder::finish);
        let live = self.live.map(|l| {
            let (p, s) = (l.port(), l.stats());
            l.stop();
            (p, s)
        });
        Finished {
            recording,
            live,
            ros2,
        }
    }
}

fn start_ros2(
    config: &Config,
    robot: &Robot,
    inputs: &InputQueue,
    recorder: Option<&record::Recorder>,
) -> crate::Result<ros2::Ros2Node> {
    use wire::Clock as _;
    let clock = inputs.clock();
    // The e-stop topic is read whatever the input; Twist and Joy drive only as the input.
    let sink = ros2::node::RosInput {
        queue: inputs.clone(),
        drive: config.input.kind == InputKind::Ros2,
    };
    let epoch_ns = record::unix_now_ns().saturating_sub(clock.now_us() * 1000);
    let urdf = kinematics::urdf::robot_urdf_string(robot)
        .map_err(|e| crate::StationError::refused(format!("writing the URDF: {e}")))?;
    let node = ros2::Ros2Node::start(
        &config.ros2,
        robot,
        urdf,
        epoch_ns,
        sink,
        recorder
            .filter(|_| config.record.enabled)
            .map(|r| r.sender.drop_counter()),
    )?;
    let ns = config.ros2.namespace_for(&robot.description().name);
    let _ = writeln!(
        std::io::stderr().lock(),
        "ros2: /{ns} on domain {} (joint_states, /tf, robot_description, /diagnostics)",
        config.ros2.domain_id
    );
    Ok(node)
}

fn start_recorder(
    config: &Config,
    robot: &Robot,
    latest: &Latest,
) -> crate::Result<(record::Recorder, Option<PathBuf>)> {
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
            .map_err(|e| crate::StationError::refused(format!("writing the URDF: {e}")))?,
        config_toml: toml::to_string(config).unwrap_or_default(),
        robot_toml: toml::to_string(robot.description()).unwrap_or_default(),
        machine: config.fleet_machine(),
        epoch_ns,
        latest: (config.live.image_hz > 0.0).then(|| latest.clone()),
    };
    let r = record::Recorder::start(robot.clone(), options)?;
    if let Some(p) = &path {
        tracing::info!(path = %p.display(), "recording to {}", p.display());
    }
    Ok((r, path))
}
