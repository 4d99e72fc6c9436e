//! Command-line arguments of every subcommand, and the parsers that reject bad numbers early.

use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Args, Parser, Subcommand};
use robot_sim::process::TruthSink;

#[derive(Debug, Parser)]
#[command(name = "vcrd", version, about = "vcr: the virtual construction robot")]
pub struct Cli {
    #[command(subcommand)]
    pub command: CliCommand,
}

#[derive(Debug, Subcommand)]
pub enum CliCommand {
    /// Forward kinematics: every frame, the fingertips and the cylinders for five chain angles.
    Fk(FkArgs),
    /// Inverse kinematics: joint angles and cylinder strokes for an upper-fingertip target.
    Ik(IkArgs),
    /// Print the robot's URDF.
    Urdf(RobotArg),
    /// Gripper–brick contacts, clearances and grasp state at one pose.
    Contacts(ContactsArgs),
    /// Render the robot (and optionally its delayed ghost) to a PNG, headless.
    Render(RenderArgs),
    /// The simulated robot: the far end of the link, as a separate process.
    RobotSim(RobotSimArgs),
    /// The onboard controller on the machine's computer: the robot's end of the link, driving
    /// the valve drives and reading the encoders on the machine's CANopen bus.
    Onboard(OnboardArgs),
    /// Evaluate the delay-compensating predictor against the simulated robot.
    EvalPredictor(EvalArgs),
    /// Run the daemon: control loop, predictor, safety, operator input and the link.
    Run(RunArgs),
    /// Summarise a recording, render it to PNG frames, or serve it to the Foxglove app.
    Replay(ReplayArgs),
    /// Run a scenario end to end (predictor on and off) and write its report.
    Experiment(ExperimentArgs),
    /// Check a configuration and every file it names, as `run` would, starting nothing.
    CheckConfig(CheckConfigArgs),
    /// The registration beside a real depth camera at the site: its ROS 2 driver's depth and
    /// calibration and the machine's joint states in, the registered world out to the daemon.
    DepthSite(DepthSiteArgs),
    /// Receive a site camera's RTP H.264 stream as its SDP describes it, decode it, and say
    /// what arrived (frames, size, bitrate, loss, capture times); keep the last picture.
    Camera(CameraArgs),
    /// List the fleet the configuration's `[link.zenoh]` session reaches: every machine, its
    /// site, state, holder, link delay and the age of its latest telemetry.
    Fleet(FleetArgs),
}

#[derive(Debug, Args)]
pub struct FleetArgs {
    /// The station's configuration, whose `[link.zenoh]` names the routers (default:
    /// /etc/vcr/vcrd.toml where it exists).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// How long to wait for the machines' answers.
    #[arg(long, default_value_t = 2.0, value_parser = parse_positive_seconds)]
    pub timeout_s: f64,
    /// One JSON object a machine instead of the table.
    #[arg(long, conflicts_with = "window")]
    pub json: bool,
    /// The operations centre's board: a window of its own showing every machine's state,
    /// surveyed again each second, until it is closed (or SIGINT, or --duration).
    #[arg(long)]
    pub window: bool,
    #[command(flatten)]
    pub end: EndArgs,
}

#[derive(Debug, Args)]
pub struct DepthSiteArgs {
    /// The configuration: `[depth.site]`, `[depth.sensor]`, `[scene]`, `[ros2] domain_id`,
    /// `link.key_file` and `robot` (default: /etc/vcr/vcrd.toml where it exists).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub end: EndArgs,
}

#[derive(Debug, Args)]
pub struct CameraArgs {
    /// The stream's SDP (an IP camera's, an encoder's, or one vcr wrote).
    #[arg(long, value_name = "FILE")]
    pub sdp: PathBuf,
    /// Stop after this many decoded frames.
    #[arg(long, default_value_t = 30)]
    pub frames: u64,
    /// Give up after this long.
    #[arg(long, default_value_t = 10.0, value_parser = parse_positive_seconds)]
    pub timeout_s: f64,
    /// Write the last decoded picture here.
    #[arg(long, value_name = "FILE")]
    pub png: Option<PathBuf>,
}

fn parse_positive_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() && v > 0.0 && v <= 3600.0 {
        Ok(v)
    } else {
        Err(format!("{v} s is outside (0, 3600]"))
    }
}

#[derive(Debug, Args)]
pub struct CheckConfigArgs {
    /// The configuration (default: /etc/vcr/vcrd.toml where it exists, else the defaults).
    pub file: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct RobotArg {
    /// Robot description (TOML); default: the built-in lab machine.
    #[arg(long, value_name = "FILE")]
    pub robot: Option<PathBuf>,
}

/// A pose on the command line: the five chain angles and the opening.
#[derive(Debug, Args)]
pub struct PoseArgs {
    /// θ1..θ5, comma-separated (radians unless --deg).
    #[arg(long, value_name = "T1,T2,T3,T4,T5", value_parser = parse_joints, allow_hyphen_values = true)]
    pub joints: [f64; 5],
    /// Angle between the fingers (default: the description's default opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub opening: Option<f64>,
    /// Angles on the command line are in degrees.
    #[arg(long)]
    pub deg: bool,
}

impl PoseArgs {
    /// An angle from the command line in radians.
    pub fn rad(&self, v: f64) -> f64 {
        if self.deg { v.to_radians() } else { v }
    }

    pub fn joints_rad(&self) -> [f64; 5] {
        self.joints.map(|v| self.rad(v))
    }

    /// The opening, or the description's default.
    pub fn opening_rad(&self, robot: &kinematics::Robot) -> f64 {
        self.opening
            .map(|v| self.rad(v))
            .unwrap_or(robot.description().gripper.default_opening_rad)
    }
}

#[derive(Debug, Args)]
pub struct FkArgs {
    #[command(flatten)]
    pub pose: PoseArgs,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct IkArgs {
    /// Upper fingertip position x,y,z in metres, base frame (Y up).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_target, allow_hyphen_values = true)]
    pub target: [f64; 3],
    /// Gripper pitch above horizontal (default: the solver picks, see the kinematics docs).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub pitch: Option<f64>,
    /// Angle between the fingers (default: the description's default opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub opening: Option<f64>,
    /// Angles on the command line are in degrees.
    #[arg(long)]
    pub deg: bool,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct ContactsArgs {
    #[command(flatten)]
    pub pose: PoseArgs,
    /// A brick: x,y,z of the centre of its bottom face (m, base frame) and yaw about +y; repeat
    /// for more bricks.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Directory of part meshes (`NAME.stl`); default: the built-in meshes.
    #[arg(long, value_name = "DIR")]
    pub meshes: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The robot drawn solid.
    #[command(flatten)]
    pub pose: PoseArgs,
    /// θ1..θ5 of a second robot drawn as a translucent ghost (the delayed real machine).
    #[arg(long, value_name = "T1,T2,T3,T4,T5", value_parser = parse_joints, allow_hyphen_values = true)]
    pub ghost_joints: Option<[f64; 5]>,
    /// The ghost's opening (default: the same as --opening).
    #[arg(long, value_parser = parse_finite, allow_hyphen_values = true)]
    pub ghost_opening: Option<f64>,
    /// A brick: x,y,z of the centre of its bottom face and yaw about +y; repeat for more.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Output PNG.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1280, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub width: u32,
    #[arg(long, default_value_t = 720, value_parser = clap::value_parser!(u32).range(1..=8192))]
    pub height: u32,
    /// operator, side, top, gripper or orbit:YAW,PITCH[,DISTANCE] (degrees, metres).
    #[arg(long, default_value = "operator", value_parser = parse_camera)]
    pub camera: render::CameraName,
    /// MSAA samples: 4 (anti-aliased) or 1.
    #[arg(long, default_value_t = 4, value_parser = parse_msaa)]
    pub msaa: u32,
    /// Directory of part meshes (`NAME.stl`); default: the built-in meshes.
    #[arg(long, value_name = "DIR")]
    pub meshes: Option<PathBuf>,
    #[command(flatten)]
    pub robot: RobotArg,
}

fn parse_msaa(s: &str) -> Result<u32, String> {
    match s {
        "1" => Ok(1),
        "4" => Ok(4),
        _ => Err(format!("`{s}`: MSAA takes 1 or 4 samples")),
    }
}

fn parse_camera(s: &str) -> Result<render::CameraName, String> {
    s.parse()
}

fn parse_input_kind(s: &str) -> Result<config::InputKind, String> {
    use serde::Deserialize as _;
    use serde::de::IntoDeserializer as _;
    config::InputKind::deserialize(s.into_deserializer())
        .map_err(|e: serde::de::value::Error| e.to_string())
}

fn parse_finite(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(format!("`{s}` is not a finite number"))
    }
}

fn parse_list<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').collect();
    if parts.len() != N {
        return Err(format!(
            "expected {N} comma-separated numbers, got {}",
            parts.len()
        ));
    }
    let mut out = [0.0; N];
    for (dst, part) in out.iter_mut().zip(parts) {
        *dst = parse_finite(part)?;
    }
    Ok(out)
}

fn parse_joints(s: &str) -> Result<[f64; 5], String> {
    parse_list::<5>(s)
}

fn parse_target(s: &str) -> Result<[f64; 3], String> {
    parse_list::<3>(s)
}

fn parse_brick(s: &str) -> Result<[f64; 4], String> {
    parse_list::<4>(s)
}

#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("transport").required(true))]
#[command(group = clap::ArgGroup::new("bus").required(true))]
pub struct OnboardArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    /// The machine's CANopen bus through a USB–CAN adapter speaking slcan.
    #[arg(long, group = "bus", value_name = "PATH")]
    pub bus_slcan: Option<String>,
    /// The machine's CANopen bus on a SocketCAN interface (bitrate set with `ip link`).
    #[arg(long, group = "bus", value_name = "IFACE")]
    pub bus_can: Option<String>,
    /// The slcan adapter's serial speed.
    #[arg(long, default_value_t = 115_200)]
    pub bus_baud: u32,
    /// The hardware enable output: a GPIO line as CHIP:LINE (`/dev/gpiochip0:17`), up while
    /// the drives may move, dropped on an e-stop. Without it there is none (said at start).
    #[arg(long, value_name = "CHIP:LINE")]
    pub enable_gpio: Option<String>,
    /// Telemetry rate, sent whether or not commands arrive.
    #[arg(long, default_value_t = 100.0)]
    pub telemetry_hz: f64,
    /// No valid command for this long: the drives hold (default: the robot description's
    /// `controller.watchdog_s`).
    #[arg(long)]
    pub watchdog_ms: Option<f64>,
    #[command(flatten)]
    pub end: EndArgs,
    #[command(flatten)]
    pub robot: RobotArg,
}

/// The robot's end of the link: exactly one transport (the command declares the group).
#[derive(Debug, Args)]
pub struct LinkArgs {
    /// Serial port (COBS frames).
    #[arg(long, group = "transport", value_name = "PATH")]
    pub serial: Option<String>,
    /// Serial port speaking slcan, as a USB–CAN adapter with the robot behind it.
    #[arg(long, group = "transport", value_name = "PATH")]
    pub slcan: Option<String>,
    /// SocketCAN interface.
    #[arg(long, group = "transport", value_name = "IFACE")]
    pub can: Option<String>,
    /// UDP address to bind (answers whoever sends to it, unless --udp-peer is given).
    #[arg(long, group = "transport", value_name = "ADDR")]
    pub udp: Option<String>,
    /// The fleet's Zenoh session: a TOML file naming this machine, the stations that may take
    /// it each with its own key file, and the routers (docs/fleet.md).
    #[arg(long, group = "transport", value_name = "FILE")]
    pub zenoh: Option<PathBuf>,
    /// With --udp: the daemon's address, sent to from the start.
    #[arg(long, requires = "udp", value_name = "ADDR")]
    pub udp_peer: Option<std::net::SocketAddr>,
    /// The link key (32 raw bytes or 64 hex digits): accept only frames authenticated with
    /// it, and seal every frame sent (serial and UDP; required for UDP beyond loopback).
    #[arg(long, value_name = "FILE")]
    pub key_file: Option<PathBuf>,
    #[arg(long, default_value_t = 921_600)]
    pub baud: u32,
    /// CANopen-style node id of the robot.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=127))]
    pub node: u8,
}

#[derive(Debug, Args)]
#[command(group = clap::ArgGroup::new("transport").required(true))]
pub struct RobotSimArgs {
    #[command(flatten)]
    pub link: LinkArgs,
    /// No link: serve the machine's devices as CANopen nodes on this slcan line (a USB–CAN
    /// adapter, a pseudo-terminal) with the plant behind them, for `vcrd onboard` to drive.
    #[arg(long, group = "transport", value_name = "PATH")]
    pub devices_slcan: Option<String>,
    /// One-way delay added in each direction.
    #[arg(long, default_value_t = 0.0)]
    pub delay_ms: f64,
    #[arg(long, default_value_t = 0.0)]
    pub jitter_ms: f64,
    /// Loss probability in each direction.
    #[arg(long, default_value_t = 0.0)]
    pub loss: f64,
    #[arg(long, default_value_t = 0.0)]
    pub duplicate: f64,
    #[arg(long, default_value_t = 0.0)]
    pub reorder: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Telemetry rate, sent whether or not commands arrive.
    #[arg(long, default_value_t = 100.0)]
    pub telemetry_hz: f64,
    /// No valid command for this long: valves close, the machine holds (default: the robot
    /// description's `controller.watchdog_s`).
    #[arg(long)]
    pub watchdog_ms: Option<f64>,
    /// How far the simulated machine's parameters stray from the nominal model (fraction).
    #[arg(long, default_value_t = 0.0)]
    pub mismatch: f64,
    /// The machine's structure: `nominal` (the predictor's model, its parameters off by
    /// `--mismatch`) or `detailed` (a shared pump, second-order spools, compliance, friction,
    /// relief valves, a payload-dependent swing: the robot description's `[detailed_plant]`).
    #[arg(long, default_value = "nominal")]
    pub plant: plant::PlantKind,
    /// Scale of the sensor noise (1 = the robot description's `[controller]` noise).
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    /// Mass held in the gripper beyond any brick it grasps.
    #[arg(long, default_value_t = 0.0)]
    pub payload_kg: f64,
    /// A brick on the work surface: x,y,z of its bottom face's centre (m, base frame) and yaw
    /// (rad); repeat for more. The simulated machine grasps it for real: its weight loads the
    /// cylinders while it is held, and where it ends up is in the ground truth.
    #[arg(long = "brick", value_name = "X,Y,Z,YAW", value_parser = parse_brick, allow_hyphen_values = true)]
    pub bricks: Vec<[f64; 4]>,
    /// Mass of each brick (default: the robot description's `masses.brick_kg`).
    #[arg(long)]
    pub brick_mass_kg: Option<f64>,
    /// Ground truth (not sent over the link), one JSON object per telemetry tick.
    #[arg(long, value_name = "FILE")]
    pub truth: Option<PathBuf>,
    #[command(flatten)]
    pub end: EndArgs,
    #[command(flatten)]
    pub robot: RobotArg,
}

/// When a machine-side process ends, besides SIGINT and SIGTERM.
#[derive(Debug, Args)]
pub struct EndArgs {
    /// Stop after this many seconds and print a summary (default: run until stopped).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Stop when standard input closes (so that it ends with the process that started it,
    /// however that ends).
    #[arg(long)]
    pub exit_on_stdin_close: bool,
}

#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Print a JSON array instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Seconds of scripted motion per condition.
    #[arg(long, default_value_t = 30.0)]
    pub duration: f64,
    /// One-way delays to evaluate, ms: commas or spaces between them (`0,250,1000` or
    /// `0 250 1000`).
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "0,100,250,500,1000")]
    pub delays_ms: Vec<f64>,
    #[arg(long, default_value_t = 0.05)]
    pub loss: f64,
    /// Losses in bursts of this mean length (Gilbert–Elliott, `--loss` the long-run share)
    /// instead of one by one.
    #[arg(long, default_value_t = 0.0)]
    pub loss_burst_ms: f64,
    #[arg(long, default_value_t = 0.15)]
    pub mismatch: f64,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
    /// The simulated machine: `nominal` (the predictor's own model, off by `--mismatch`) or
    /// `detailed` (the robot description's `[detailed_plant]` as well).
    #[arg(long, default_value = "nominal")]
    pub plant: plant::PlantKind,
    /// Give the predictor the robot's clock offset, as synchronized clocks (PTP, GPS) would,
    /// instead of estimating it from the exchanges.
    #[arg(long)]
    pub synchronized_clocks: bool,
    #[command(flatten)]
    pub robot: RobotArg,
}

#[derive(Debug, Args)]
pub struct ExperimentArgs {
    /// The scenario.
    #[arg(long, default_value = "assets/scenarios/paper_iv.toml")]
    pub scenario: PathBuf,
    /// Where the report, figures, recordings and summary go.
    #[arg(long, default_value = "target/experiment")]
    pub out: PathBuf,
    /// Skip the run with the predictor off.
    #[arg(long)]
    pub no_baseline: bool,
    /// Skip the figures (renders and plots): numbers only.
    #[arg(long)]
    pub no_figures: bool,
    /// Re-make the report from the recordings already in the output folder, without running.
    #[arg(long)]
    pub reuse: bool,
    /// Through the machine's whole chain: the onboard controller driving the valve drives and
    /// encoders as CANopen nodes over a bus, the plant behind them (`[sim] bus`).
    #[arg(long)]
    pub bus: bool,
    /// With `--bus`: a retrofit machine's sensing, inclinometers on the boom, the arm, the
    /// gripper body and the chassis instead of the three cylinders' encoders.
    #[arg(long, requires = "bus")]
    pub inclinometers: bool,
    /// Sweep over delay instead: the human operator model at each of `--delays-ms`, each
    /// display, each of `--plants`, `--seeds` each, in lockstep on a virtual clock (minutes),
    /// and the sensitivity runs unless `--no-sensitivity`.
    #[arg(long)]
    pub sweep: bool,
    /// The sweep's one-way delays, ms.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "0,125,250,500,1000,2000")]
    pub delays_ms: Vec<f64>,
    #[arg(long, default_value_t = 20)]
    pub seeds: u32,
    /// The sweep's plants.
    #[arg(long, value_delimiter = ',', num_args = 1.., default_value = "nominal,detailed")]
    pub plants: Vec<plant::PlantKind>,
    /// Sweep runs at once (threads; default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Leave out the sensitivity runs (each operator parameter at ±20 %).
    #[arg(long)]
    pub no_sensitivity: bool,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Daemon configuration (TOML); default: /etc/vcr/vcrd.toml where a package installed
    /// it, else the built-in defaults.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Run against the built-in simulated robot over a conditioned link (the default link).
    #[arg(long)]
    pub sim: bool,
    /// Stop by itself after this many seconds, as on SIGINT.
    #[arg(long)]
    pub duration: Option<f64>,
    /// Control rate, overriding the config (Hz).
    #[arg(long)]
    pub rate_hz: Option<f64>,
    /// The operator input, overriding the config's `[input] kind`: task (the default: the
    /// paper's task, trip after trip), demo (every joint moved in turn), gamepad, keyboard, …
    #[arg(long, value_name = "KIND", value_parser = parse_input_kind)]
    pub input: Option<config::InputKind>,
    /// Print the default configuration, every key documented, and exit.
    #[arg(long)]
    pub print_default_config: bool,
    /// Run the control thread under SCHED_FIFO at this priority (1–99; 0: normal priority),
    /// where permitted; overrides `control.rt_priority`.
    #[arg(long, value_name = "PRIORITY", value_parser = clap::value_parser!(u8).range(0..=99))]
    pub rt_priority: Option<u8>,
    /// Lock the daemon's memory into RAM (mlockall), where permitted.
    #[arg(long)]
    pub lock_memory: bool,
    /// Record to this MCAP file (default: a new file in the config's record.dir).
    #[arg(long, value_name = "FILE", conflicts_with = "no_record")]
    pub record: Option<PathBuf>,
    /// Record nothing.
    #[arg(long)]
    pub no_record: bool,
    /// Serve no live view.
    #[arg(long)]
    pub no_live: bool,
    /// Join the ROS 2 graph (the config's `[ros2]`: namespace, domain).
    #[arg(long)]
    pub ros2: bool,
    /// Live view port, overriding the config (0: any free port, printed at start).
    #[arg(long, value_name = "PORT")]
    pub live_port: Option<u16>,
    /// Run without the operator's window, even where a display is available.
    #[arg(long)]
    pub no_window: bool,
    /// Run without the site's video: no camera is received, the simulated robot renders none.
    #[arg(long)]
    pub no_video: bool,
    /// Write the window's last presented frame to this PNG file when the run ends.
    #[arg(long, value_name = "FILE", conflicts_with = "no_window")]
    pub screenshot: Option<PathBuf>,
}

/// The machine's end of the fleet's link from its Zenoh file; the stations' key files and the
/// cameras' SDP files are found relative to the file.
fn zenoh_address(
    file: &std::path::Path,
    robot: &kinematics::Robot,
    watchdog_ms: f64,
) -> anyhow::Result<transport::LinkAddress> {
    let text = std::fs::read_to_string(file)
        .with_context(|| format!("reading the Zenoh file {}", file.display()))?;
    let mut settings: fleet_zenoh::ZenohSettings =
        toml::from_str(&text).with_context(|| format!("in {}", file.display()))?;
    let dir = file.parent().unwrap_or(std::path::Path::new("."));
    for s in &mut settings.stations {
        s.key_file = dir.join(&s.key_file);
    }
    for c in &mut settings.cameras {
        c.sdp_file = dir.join(&c.sdp_file);
    }
    let d = robot.description();
    Ok(transport::LinkAddress::Zenoh {
        settings: Box::new(settings),
        end: transport::ZenohEnd::Machine {
            description_name: d.name.clone(),
            description_hash: fleet::announce::description_hash(&serde_json::to_vec(d)?),
            lease_ms: watchdog_ms.round() as u64,
        },
    })
}

impl LinkArgs {
    /// The transport these arguments name (clap makes exactly one of them present), for a
    /// machine with this robot description whose watchdog is `watchdog_ms`.
    pub fn address(
        &self,
        robot: &kinematics::Robot,
        watchdog_ms: f64,
    ) -> anyhow::Result<Option<transport::LinkAddress>> {
        if let Some(file) = &self.zenoh {
            return zenoh_address(file, robot, watchdog_ms).map(Some);
        }
        Ok(self.wired_address())
    }

    fn wired_address(&self) -> Option<transport::LinkAddress> {
        use transport::{LinkAddress, SlcanRole};
        if let Some(path) = &self.serial {
            return Some(LinkAddress::Serial {
                path: path.clone(),
                baud: self.baud,
            });
        }
        if let Some(path) = &self.slcan {
            return Some(LinkAddress::Slcan {
                path: path.clone(),
                baud: self.baud,
                role: SlcanRole::Adapter,
                node: self.node,
            });
        }
        if let Some(bind) = &self.udp {
            return Some(LinkAddress::Udp {
                bind: bind.clone(),
                peer: self.udp_peer,
            });
        }
        self.can.as_ref().map(|iface| LinkAddress::Can {
            iface: iface.clone(),
            node: self.node,
        })
    }

    /// The link key, read from its file, if one is named.
    pub fn key(&self) -> anyhow::Result<Option<wire::auth::Key>> {
        self.key_file
            .as_deref()
            .map(config::read_key_file)
            .transpose()
            .map_err(Into::into)
    }
}

impl RobotSimArgs {
    /// The simulated machine these arguments state.
    fn machine(&self) -> plant::SimulatedMachine {
        plant::SimulatedMachine {
            delay_ms: self.delay_ms,
            jitter_ms: self.jitter_ms,
            loss: self.loss,
            loss_burst_ms: 0.0,
            duplicate: self.duplicate,
            reorder: self.reorder,
            burst_probability: 0.0,
            burst_ms: 0.0,
            mismatch: self.mismatch,
            plant: self.plant,
            seed: self.seed,
            // --duration ends this process instead.
            power_off_after_s: 0.0,
            // The devices on a bus are --devices-slcan, a process of their own.
            bus: false,
            radio: wire::radio::RadioLinkConfig::default(),
        }
    }

    /// The devices' process these arguments state (`--devices-slcan`), on the bus of `robot`.
    pub fn devices_options(
        &self,
        path: &str,
        robot: &kinematics::Robot,
    ) -> anyhow::Result<robot_sim::devices_process::DevicesOptions> {
        let d = robot.description();
        let bitrate_code = transport::slcan_bitrate_code(d.bus.bitrate)
            .with_context(|| format!("slcan has no code for bus.bitrate {}", d.bus.bitrate))?;
        Ok(robot_sim::devices_process::DevicesOptions {
            bus: transport::BusAddress::Slcan {
                path: path.to_owned(),
                baud: self.link.baud,
                bitrate_code,
            },
            machine: self.machine(),
            site: robot_sim::process::SiteOptions {
                payload_kg: self.payload_kg,
                bricks: self.bricks.clone(),
                brick_mass_kg: self.brick_mass_kg.unwrap_or(d.masses.brick_kg),
                changes: Vec::new(),
                truth: self.truth.clone().map_or(TruthSink::None, TruthSink::File),
                watch: None,
            },
            truth_hz: self.telemetry_hz,
            duration_s: self.end.duration,
        })
    }

    pub fn options(
        &self,
        robot: &kinematics::Robot,
    ) -> anyhow::Result<robot_sim::process::SimOptions> {
        let watchdog_ms = self
            .watchdog_ms
            .unwrap_or(robot.description().controller.watchdog_s * 1e3);
        let link = self
            .link
            .address(robot, watchdog_ms)?
            .context("no transport given")?;
        let key = self.link.key()?;
        Ok(robot_sim::process::SimOptions {
            link,
            key,
            machine: self.machine(),
            telemetry_hz: self.telemetry_hz,
            watchdog_ms: self.watchdog_ms,
            noise: self.noise,
            payload_kg: self.payload_kg,
            bricks: self.bricks.clone(),
            brick_mass_kg: self.brick_mass_kg,
            site: collision::site::SiteDifference::default(),
            truth: self.truth.clone().map_or(TruthSink::None, TruthSink::File),
            watch: None,
            duration_s: self.end.duration,
            radio: None,
        })
    }
}

impl EvalArgs {
    pub fn options(&self) -> experiment::eval::EvalOptions {
        experiment::eval::EvalOptions {
            json: self.json,
            duration_s: self.duration,
            delays_ms: self.delays_ms.clone(),
            loss: self.loss,
            loss_burst_ms: self.loss_burst_ms,
            mismatch: self.mismatch,
            seed: self.seed,
            plant: self.plant,
            synchronized_clocks: self.synchronized_clocks,
        }
    }
}

impl ExperimentArgs {
    pub fn options(&self) -> experiment::ExperimentOptions {
        experiment::ExperimentOptions {
            scenario: self.scenario.clone(),
            out: self.out.clone(),
            baseline: !self.no_baseline,
            figures: !self.no_figures,
            reuse: self.reuse,
        }
    }

    pub fn sweep_options(&self) -> experiment::sweep::SweepOptions {
        experiment::sweep::SweepOptions {
            scenario: self.scenario.clone(),
            out: self.out.clone(),
            delays_ms: self.delays_ms.clone(),
            seeds: self.seeds,
            plants: self.plants.clone(),
            jobs: self.jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZero::get)
            }),
            sensitivity: !self.no_sensitivity,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lists_reject_wrong_counts_and_non_finite_numbers() {
        assert_eq!(parse_joints("0,1,2,3,-4"), Ok([0.0, 1.0, 2.0, 3.0, -4.0]));
        assert!(parse_joints("0,1,2,3").is_err());
        assert!(parse_joints("0,1,2,3,x").is_err());
        assert!(parse_joints("0,1,2,3,NaN").is_err());
        assert!(parse_target("0,inf,0").is_err());
    }

    #[test]
    fn delays_take_commas_or_spaces_and_the_help_shows_a_form_that_parses() {
        use clap::{CommandFactory as _, Parser as _};
        let delays = |args: &[&str]| match Cli::try_parse_from(args).map(|c| c.command) {
            Ok(CliCommand::EvalPredictor(e)) => e.delays_ms,
            other => panic!("{other:?}"),
        };
        let want = [0.0, 250.0, 1000.0];
        assert_eq!(
            delays(&["vcrd", "eval-predictor", "--delays-ms", "0,250,1000"]),
            want
        );
        assert_eq!(
            delays(&["vcrd", "eval-predictor", "--delays-ms", "0", "250", "1000"]),
            want
        );
        let help = Cli::command()
            .find_subcommand_mut("eval-predictor")
            .unwrap()
            .render_long_help()
            .to_string();
        let shown = help
            .split("[default: ")
            .find(|s| s.starts_with('0'))
            .and_then(|s| s.split(']').next())
            .unwrap();
        assert_eq!(
            delays(&["vcrd", "eval-predictor", "--delays-ms", shown]),
            [0.0, 100.0, 250.0, 500.0, 1000.0]
        );
    }
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The MCAP recording.
    pub file: PathBuf,
    /// Render the predictive display (predicted robot solid, real robot ghost) to PNG frames
    /// in this folder.
    #[arg(long, value_name = "DIR")]
    pub render: Option<PathBuf>,
    /// Frames per second of recording time, with --render.
    #[arg(long, default_value_t = 5.0)]
    pub fps: f64,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 360)]
    pub height: u32,
    /// Camera, with --render: operator, side, top, gripper or orbit:YAW,PITCH[,DIST].
    #[arg(long, default_value = "operator")]
    pub camera: render::CameraName,
    /// Serve the recording to the Foxglove app, paced as recorded, once a client connects.
    #[arg(long)]
    pub live: bool,
    /// Live view port (0: any free port).
    #[arg(long, default_value_t = 8765)]
    pub live_port: u16,
    /// Playback speed, with --live.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Print a JSON topic's messages instead, one per line with its time (s from the start).
    #[arg(long, value_name = "TOPIC")]
    pub topic: Option<String>,
    /// Play the recording in the operator's window, with a timeline, until it is closed.
    #[arg(long)]
    pub window: bool,
    /// With --window: close it by itself after this many seconds.
    #[arg(long, requires = "window")]
    pub duration: Option<f64>,
    /// With --window: write its last presented frame to this PNG file when it closes.
    #[arg(long, value_name = "FILE", requires = "window")]
    pub screenshot: Option<PathBuf>,
}
