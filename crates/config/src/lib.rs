//! The daemon's configuration (TOML). Every key is optional; `vcrd run --print-default-config`
//! prints the defaults with a comment on each key, and a test keeps that text and these types
//! in step. Where it is read from (`read`), and the check of every file it names
//! (`check_files`), which `run` and `check-config` share.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use control::operator::Mode;
use control::safety::SafetyConfig;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Robot description file; empty for the built-in machine.
    pub robot: String,
    pub control: ControlConfig,
    pub link: LinkConfig,
    pub sim: plant::SimulatedMachine,
    pub input: InputConfig,
    pub predictor: PredictorConfig,
    pub safety: SafetyConfig,
    pub status: StatusConfig,
    pub record: RecordConfig,
    pub live: live::LiveConfig,
    pub ros2: ros2::Ros2Config,
    pub window: window::WindowConfig,
    pub scene: SceneConfig,
    pub metrics: metrics::MetricsConfig,
    pub video: VideoConfig,
    pub depth: DepthConfig,
    /// How the simulated robot's site differs from `[scene]` (`link.transport = "sim"`).
    pub site: collision::site::SiteDifference,
}

impl Default for Config {
    /// The README's run: the paper's brick on the work surface, and the simulated site's
    /// brick 40 mm along it and 3° off that place, for the registration to correct.
    fn default() -> Self {
        Self {
            robot: String::new(),
            control: ControlConfig::default(),
            link: LinkConfig::default(),
            sim: plant::SimulatedMachine::default(),
            input: InputConfig::default(),
            predictor: PredictorConfig::default(),
            safety: SafetyConfig::default(),
            status: StatusConfig::default(),
            record: RecordConfig::default(),
            live: live::LiveConfig::default(),
            ros2: ros2::Ros2Config::default(),
            window: window::WindowConfig::default(),
            scene: SceneConfig::default(),
            metrics: metrics::MetricsConfig::default(),
            video: VideoConfig::default(),
            depth: DepthConfig::default(),
            site: collision::site::SiteDifference {
                brick_offsets: vec![[0.0, 0.0, 0.04, 0.05]],
                ..Default::default()
            },
        }
    }
}

/// The site's depth sensor and the registration of the virtual world to it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthConfig {
    pub enabled: bool,
    /// Registered poses replace the configured ones; off, the world stays as configured and
    /// the registration only reports how far the site is from it.
    pub follow: bool,
    /// Where a real sensor's frames come from (`host:port` to listen on); empty: the
    /// simulated robot's sensor.
    pub listen: String,
    pub sensor: depth::sensor::DepthSensor,
    /// `vcrd depth-site`: the registration beside a real depth camera.
    pub site: site_sensors::depth_site::DepthSiteConfig,
}

impl Default for DepthConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            follow: true,
            listen: String::new(),
            sensor: depth::sensor::DepthSensor::default(),
            site: site_sensors::depth_site::DepthSiteConfig::default(),
        }
    }
}

/// The site's cameras: which there are, how the simulated ones are sent, and whether to show
/// them at all.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VideoConfig {
    pub enabled: bool,
    /// The simulated cameras' encoder's aim.
    pub bitrate_kbit_s: u32,
    /// The simulated cameras' temporal layers: with 2, every other frame is one that no
    /// later frame is predicted from, so that its loss costs that frame alone; 1 for none.
    pub temporal_layers: u8,
    /// 4: the simulated cameras render anti-aliased edges, as a lens blurs them; 1: none.
    pub msaa_samples: u32,
    pub cameras: Vec<optics::camera::Camera>,
    /// The simulated cameras' rate control (`[video.rate_control]`): their bitrates from the
    /// room the operator side's arrival reports show, `bitrate_kbit_s` where it is off.
    pub rate_control: congestion::RateConfig,
    /// The simulated cameras' repair packets against loss (`[video.fec]`).
    pub fec: video::fec::FecConfig,
    /// Lost packets asked for again where a round trip fits (`[video.nack]`): the simulated
    /// cameras answer, and a camera whose SDP offers retransmissions is asked.
    pub nack: video::rtx::NackConfig,
}

impl Default for VideoConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            bitrate_kbit_s: 800,
            temporal_layers: 2,
            msaa_samples: 1,
            cameras: optics::camera::default_cameras(),
            rate_control: congestion::RateConfig::default(),
            fec: video::fec::FecConfig::default(),
            nack: video::rtx::NackConfig::default(),
        }
    }
}

impl VideoConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(50..=20_000).contains(&self.bitrate_kbit_s) {
            return Err(format!(
                "video.bitrate_kbit_s = {} is outside [50, 20000]",
                self.bitrate_kbit_s
            ));
        }
        if !(1..=4).contains(&self.temporal_layers) {
            return Err(format!(
                "video.temporal_layers = {} is outside [1, 4]",
                self.temporal_layers
            ));
        }
        self.rate_control
            .validate()
            .map_err(|e| format!("video.rate_control.{e}"))?;
        self.fec.validate().map_err(|e| format!("video.fec.{e}"))?;
        self.nack
            .validate()
            .map_err(|e| format!("video.nack.{e}"))?;
        if ![1, 4].contains(&self.msaa_samples) {
            return Err(format!(
                "video.msaa_samples = {} is neither 1 nor 4",
                self.msaa_samples
            ));
        }
        for (k, c) in self.cameras.iter().enumerate() {
            c.validate().map_err(|e| format!("video.cameras: {e}"))?;
            let name_ok = !c.name.is_empty()
                && c.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_' || ch == '-');
            if !name_ok {
                return Err(format!(
                    "video.cameras: the name {:?} must be letters, digits, _ or - (it names topics and frames)",
                    c.name
                ));
            }
            if self.cameras[..k].iter().any(|o| o.name == c.name) {
                return Err(format!("video.cameras: two cameras are named {:?}", c.name));
            }
        }
        Ok(())
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    pub enabled: bool,
    pub dir: String,
    pub path: String,
    pub state_hz: f64,
    pub queue_len: usize,
    pub flush_interval_s: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            dir: "recordings".into(),
            path: String::new(),
            state_hz: 50.0,
            queue_len: 8192,
            flush_interval_s: 1.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SceneConfig {
    /// Bricks on the work surface: x, y, z (m, base frame, y up) and yaw (rad).
    pub bricks: Vec<[f64; 4]>,
}

impl Default for SceneConfig {
    /// The paper's brick, where the built-in task picks it up: 1.2 m ahead, across the swing
    /// plane.
    fn default() -> Self {
        Self {
            bricks: vec![[1.2, 0.0, 0.0, core::f64::consts::FRAC_PI_2]],
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    pub rate_hz: f64,
    pub mode: Mode,
    pub wait: WaitMode,
    pub spin_margin_us: u64,
    pub cpu_idle: CpuIdle,
    /// The control thread's scheduler slice at normal priority, µs; 0: the kernel's.
    pub slice_us: u64,
    /// SCHED_FIFO priority of the control thread where permitted; 0: normal priority.
    pub rt_priority: u8,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TransportKind {
    Sim,
    Serial,
    Slcan,
    Can,
    Udp,
    /// The fleet's Zenoh session (`[link.zenoh]`, docs/fleet.md).
    Zenoh,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    pub transport: TransportKind,
    pub device: String,
    pub baud: u32,
    pub node: u8,
    pub local_udp: String,
    pub slcan_bitrate_code: u8,
    /// The link key's file (32 raw bytes or 64 hex digits); empty: no authentication, which
    /// only a loopback UDP link or a wired serial or CAN link allows.
    pub key_file: String,
    /// With `transport = "zenoh"`: the machine, this station, and the session.
    pub zenoh: fleet::ZenohSettings,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputKind {
    /// The paper's task, trip after trip (`input.scenario`, or the built-in one).
    Task,
    Demo,
    Script,
    Gamepad,
    /// The Foxglove app's Joystick or Teleop panel, through the live server.
    Foxglove,
    /// A scenario's scripted operator, watching the display (`input.scenario`).
    Scenario,
    /// `geometry_msgs/Twist` and `sensor_msgs/Joy` from the ROS graph (`[ros2]`).
    Ros2,
    /// Held keys in the operator's window (`[input.keyboard]`).
    Keyboard,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct InputConfig {
    pub kind: InputKind,
    pub script: String,
    pub scenario: String,
    pub gamepad: control::gamepad::GamepadMapping,
    pub keyboard: window::KeyboardMapping,
    /// The stick pattern of every stick input: gamepad, Foxglove Joy, ROS Joy.
    pub pattern: control::pattern::StickPattern,
    /// Lets the built-in scripted operators (`task`, `demo`) drive a real machine; off, a
    /// configuration that would is refused, so that the default input never moves one.
    pub scripted_on_machine: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorConfig {
    pub nominal_one_way_delay_ms: f64,
    /// Off: the operator's display shows the delayed telemetry, as without vcr.
    pub enabled: bool,
    /// Learn the machine's flow gain, lag and servo gain per axis from the telemetry; off,
    /// the nominal model's parameters stay.
    pub adaptive: bool,
    /// The robot's clock minus the daemon's, µs, where both keep one time (PTP, GPS): then
    /// it is not estimated. Absent: estimated from the exchanges.
    pub robot_clock_offset_us: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusConfig {
    pub interval_s: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            rate_hz: 500.0,
            mode: Mode::Joint,
            wait: WaitMode::Sleep,
            spin_margin_us: 50,
            cpu_idle: CpuIdle::ShallowControlCpu,
            slice_us: 100,
            rt_priority: 40,
        }
    }
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            transport: TransportKind::Sim,
            device: String::new(),
            baud: 921_600,
            node: 1,
            local_udp: "0.0.0.0:0".into(),
            slcan_bitrate_code: 6,
            key_file: String::new(),
            zenoh: fleet::ZenohSettings::default(),
        }
    }
}

impl Default for InputConfig {
    fn default() -> Self {
        Self {
            kind: InputKind::Task,
            script: String::new(),
            scenario: String::new(),
            gamepad: control::gamepad::GamepadMapping::default(),
            keyboard: window::KeyboardMapping::default(),
            pattern: control::pattern::StickPattern::Iso,
            scripted_on_machine: false,
        }
    }
}

impl Default for PredictorConfig {
    fn default() -> Self {
        Self {
            nominal_one_way_delay_ms: 250.0,
            adaptive: true,
            robot_clock_offset_us: None,
            enabled: true,
        }
    }
}

impl Default for StatusConfig {
    fn default() -> Self {
        Self { interval_s: 1.0 }
    }
}

/// Why `input.kind = "gamepad"` is refused by a build without gilrs.
/// How the control thread waits for its next tick.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitMode {
    /// An absolute-deadline sleep (`clock_nanosleep` with `TIMER_ABSTIME`), then spin for the
    /// configured margin: the CPU is idle between ticks.
    #[default]
    Sleep,
    /// Sleep to 300 µs before the deadline, then yield until it: the old loop, kept for
    /// comparison and for machines whose timer wake-ups are late.
    Spin,
}

/// How the CPUs may idle while the daemon runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CpuIdle {
    /// As the system has it.
    #[default]
    System,
    /// Only in the shallowest idle state (PM QoS: 0 µs written to `/dev/cpu_dma_latency`
    /// and held while the daemon runs). An idle CPU then polls: it gives way at once to any
    /// work, the renderer's included, but draws more power, and in a virtual machine whose
    /// every vCPU polls the host took the whole machine away for 100 ms at a time (measured:
    /// in about one 15 s run in three on the development machine).
    Shallow,
    /// Shallow on the control thread's CPU only (that CPU's PM QoS resume latency), moved
    /// with the thread when the scheduler moves it: the loop wakes on time, and the other
    /// CPUs idle as the system has it. Needs write access to
    /// `/sys/devices/system/cpu/cpu*/power/pm_qos_resume_latency_us` (root, or a group the
    /// files are given to at boot). The request is written again every second, so that one
    /// lifted by someone else is soon back. The kernel keeps these requests past the
    /// process, so the daemon lifts its own when it ends and lists the CPUs it held in a file
    /// of its own, from which the next run lifts what a killed daemon left.
    ShallowControlCpu,
}

pub const GAMEPAD_NOT_BUILT: &str = "input.kind = \"gamepad\": this vcrd was built without \
     gamepad support; build it with `--features gamepad` (gilrs, which needs `apt-get install \
     pkg-config libudev-dev`), or install the vcr package, which has it";

/// The defaults, documented key by key.
pub const DEFAULT_CONFIG: &str = r#"# vcr daemon configuration. Every key is optional; these are the defaults.

# Robot description (TOML, see assets/robot.toml); empty: the built-in lab machine.
robot = ""

[control]
rate_hz = 500.0          # fixed control rate, Hz (1 to 1000)
mode = "joint"           # operator sticks at start: "joint" (rates of each joint) or "cartesian"
wait = "sleep"           # "sleep": an absolute-deadline sleep to each tick (clock_nanosleep);
                         # "spin": sleep to 300 µs before it, then yield until it (more CPU)
spin_margin_us = 50      # with wait = "sleep": wake this early and spin the rest (the wake-up's own
                         # latency, about 50 µs on a busy machine; less under SCHED_FIFO)
cpu_idle = "shallow_control_cpu"
                         # keep the control thread's CPU in its shallowest idle state (its PM QoS
                         # resume latency; needs write access to
                         # /sys/devices/system/cpu/cpu*/power/pm_qos_resume_latency_us), so the
                         # sleeping loop wakes on time; that CPU then polls when idle, yielding at
                         # once to any work; "shallow": every CPU so (/dev/cpu_dma_latency);
                         # "system": the CPUs idle as the system has it
slice_us = 100           # at normal priority, ask the kernel (Linux 6.12+) for slices this short
                         # for the control thread, so that it preempts the display server when
                         # it wakes; 0: the kernel's own (100 to 100000 otherwise)
rt_priority = 40         # run the control thread under SCHED_FIFO at this priority (1-99) where
                         # permitted (root, CAP_SYS_NICE, or the unit's LimitRTPRIO); otherwise, or
                         # with 0, at normal priority with slice_us; --rt-priority overrides

[link]
transport = "sim"        # "sim" (the built-in simulated robot), "serial", "slcan", "can", "udp" or "zenoh"
device = ""              # serial or slcan port path, CAN interface, or the robot's UDP address
baud = 921600            # serial and slcan line speed
node = 1                 # the robot's CAN node id
local_udp = "0.0.0.0:0"  # local UDP address to bind
slcan_bitrate_code = 6   # slcan S-code: 6 = 500 kbit/s, 8 = 1 Mbit/s
key_file = ""            # the link key (32 raw bytes or 64 hex digits: `openssl rand -hex 32`),
                         # the same file as the robot's; frames are then authenticated both
                         # ways (docs/protocol.md, version 2). Required for UDP beyond loopback;
                         # with transport = "sim" a fresh key is made for the pair at each start;
                         # with "zenoh", this station's own key for the machine

[link.zenoh]             # transport = "zenoh": the machine through the fleet's routers (docs/fleet.md)
machine = ""             # the machine to drive, "site/machine" (e.g. "site-a/exc-3")
station = ""             # this station's name in the fleet (e.g. "centre-1"), as the machine knows it
mode = "peer"            # "peer", "client" (of one router) or "router"
connect = []             # routers to connect to, e.g. ["tls/centre.example.org:7447"]
listen = []              # endpoints to listen on, e.g. ["tcp/0.0.0.0:7447"]
multicast_scouting = false # find peers on the local network by multicast
                         # [link.zenoh.tls]: root_ca, certificate, private_key, mutual = true|false

[sim]                    # the simulated robot started with transport = "sim" (or --sim)
delay_ms = 250.0         # one-way delay, each direction
jitter_ms = 20.0         # ± jitter around it
loss = 0.02              # probability a message is lost, each direction
loss_burst_ms = 0.0      # > 0: losses in bursts of this mean length (Gilbert–Elliott), `loss` the share lost
duplicate = 0.0          # probability a message is delivered twice
reorder = 0.0            # probability a message may overtake earlier ones
burst_probability = 0.0  # probability per message that a delay burst (a radio fade) starts:
burst_ms = 0.0           # for this long nothing gets through, then everything held at once
mismatch = 0.1           # how far the machine's parameters stray from the model (fraction)
plant = "nominal"        # "nominal" (the model's structure) or "detailed" (a shared pump, second-order
                         # spools, compliance, friction, relief valves: the robot description's [detailed_plant])
seed = 1                 # seeds the link emulation and the mismatch
power_off_after_s = 0.0  # the simulated controller powers off after this long (0: never), to
                         # rehearse losing the machine

[sim.radio.from_machine] # the machine's uplink as a radio (docs/link.md): every flow of the direction
kbit_s = 0.0             # (telemetry, faults, the world message, video, depth) through one queue in
queue_ms = 0.0           # front of a rate; 0: no radio modelled. queue_ms: the drop-tail queue's depth
changes = []             # later rates, e.g. [{ at_s = 10.0, kbit_s = 1000.0 }, { at_s = 25.0, kbit_s = 4000.0 }]
[sim.radio.to_machine]   # the downlink the same way: the commands, the receivers' feedback
kbit_s = 0.0
queue_ms = 0.0
changes = []

[input]
kind = "task"            # "task" (the paper's task by a scripted operator: the brick picked up where the
                         # site shows it, put on its spot, brought back, and again), "demo" (every
                         # joint moved in turn, no task), "script" (a timed command file), "gamepad",
                         # "foxglove" (the app's Joystick or Teleop panel, through the live server),
                         # "scenario" (a scenario's task done once, e.g. assets/scenarios/paper_iv.toml),
                         # "ros2" (Twist and Joy from the ROS graph) or "keyboard" (keys held in the window)
script = ""              # the timed command file, for kind = "script"
scenario = ""            # the scenario file, for kind = "scenario" (and "task": empty, the paper's)
pattern = "iso"          # the sticks of a gamepad or a Joy message: "iso" (ISO 10968: left stick swing
                         # and arm, right stick boom and bucket, i.e. the wrist), "sae" (backhoe: boom
                         # and arm swapped) or "custom" ([input.gamepad] axes, [live.joy]/[ros2.joy]
                         # axes); a change in the window takes effect with the deadman released
scripted_on_machine = false  # true: "task" and "demo" may drive a real machine (transport other
                         # than "sim"); false: such a configuration is refused

[input.gamepad]          # gilrs names of the controls, for kind = "gamepad" (a build with --features gamepad)
axes = ["LeftStickX", "LeftStickY", "RightStickY", "RightStickX"]  # swing, boom, arm, wrist
signs = [-1.0, 1.0, 1.0, 1.0]   # -1 inverts an axis
open = "RightTrigger2"   # analog: opens the gripper
close = "LeftTrigger2"   # analog: closes it
deadman = "LeftTrigger"  # hold to allow motion
estop = "East"           # latches the e-stop
reset = "Select"         # clears it, with the deadman released
mode_toggle = "North"    # switches joint / Cartesian mode
dead_zone = 0.1          # stick travel ignored around the centre
full_scale = [0.4, 0.2, 0.3, 0.5, 0.8]  # rate at full deflection (rad/s; m/s in Cartesian mode)

[input.keyboard]         # for kind = "keyboard": winit's physical key names, held in the window
deadman = "Space"        # hold to allow motion
estop = "Escape"         # latches the e-stop (the window's E-STOP key, whatever the input kind)
reset = "Enter"          # clears it, with the deadman released
axes = [["KeyQ", "KeyA"], ["KeyW", "KeyS"], ["KeyE", "KeyD"], ["KeyR", "KeyF"], ["KeyT", "KeyG"]]
                         # swing, boom, arm, wrist, opening: the key for + and the key for -
rate_rad_s = [0.25, 0.15, 0.2, 0.3, 0.4]  # the rate a held key asks for

[predictor]
nominal_one_way_delay_ms = 250.0  # assumed until the link delay has been measured
enabled = true           # false: the operator's display shows the delayed telemetry instead
adaptive = true          # learn each axis's flow gain, lag and servo gain from the telemetry
# robot_clock_offset_us = 0.0  # the robot's clock minus this one's, where both keep one time
                         # (PTP, GPS); absent: estimated from the exchanges, which cannot
                         # tell the offset from a difference between the two directions' delays

[safety]
stale_input_ms = 100.0   # operator input older than this stops motion
link_timeout_ms = 300.0  # no telemetry for this long: stop commanding, alarm
soft_zone_rad = 0.1      # slow-down zone inside every joint limit
max_rate_rad_s = [0.5, 0.25, 0.35, 0.6, 1.0]     # swing, boom, arm, wrist, opening
max_accel_rad_s2 = [1.5, 1.0, 1.2, 2.5, 5.0]
surface_slow_m = 0.06    # collision guard, work surface: slow below, stop at
surface_stop_m = 0.005
machine_slow_m = 0.15    # collision guard, the machine itself
machine_stop_m = 0.03
telemetry_freeze_s = 1.0 # telemetry repeating bit for bit this long is frozen: rejected, machine
                         # held (0: off, for a simulated robot without sensor noise)
display_timeout_ms = 500.0  # the operator's window presenting no frame for this long stops motion
                         # (a re-press of the deadman after); 0: off. Only where a window is open

[status]
interval_s = 1.0         # status line period

[record]                 # every session is recorded to MCAP (Foxglove schemas)
enabled = true
dir = "recordings"       # where recordings go, named vcr-YYYYMMDD-HHMMSS.mcap (UTC)
path = ""                # a file to record to instead (never overwritten)
state_hz = 50.0          # rate of the recorded robot states (commands and telemetry: every one)
queue_len = 8192         # records waiting for the disk; beyond, they are dropped and counted
flush_interval_s = 1.0   # the file is readable up to this long before a crash

[live]                   # Foxglove WebSocket server: the same channels, live
enabled = true
host = "127.0.0.1"       # beyond loopback needs tls_cert, tls_key and token
port = 8765
tls_cert = ""            # PEM certificate chain
tls_key = ""             # PEM private key
token = ""               # clients add ?token=... to the URL (at least 16 characters)
image_hz = 0.0           # rendered predictive display on /predictive_display/compressed (0: off)
max_clients = 8          # clients at once; more are refused (each client's frames are also bounded:
                         # 64 KiB at most, 200 a second; repeated bad tokens are answered ever later)

[live.joy]               # sensor_msgs/Joy from the Joystick panel, for input kind = "foxglove"
axes = [0, 1, 4, 3, 2]   # axis index for swing, boom, arm, wrist, opening
scale = [0.3, 0.2, 0.2, 0.4, 0.5]  # rate at full deflection (rad/s)
deadman_button = 4
estop_button = 1
reset_button = 7
dead_zone = 0.0          # axis travel ignored around the centre

[metrics]                # an OpenMetrics (Prometheus) page: GET http://LISTEN/metrics
enabled = false
listen = "127.0.0.1:9465"  # loopback; a site's monitoring host needs e.g. "0.0.0.0:9465"
final_scrape_s = 0.0     # at the end, wait up to this long for one scrape of the final figures

[ros2]                   # the machine in the ROS 2 graph, over DDS (no ROS installation needed)
enabled = false          # or `vcrd run --ros2`
namespace = ""           # topics under /<namespace>; empty: from the robot's name (vcr-lab-1 -> vcr_lab_1)
domain_id = 0            # ROS_DOMAIN_ID
rate_hz = 50.0           # joint states and /tf per second (diagnostics: once a second)
queue_len = 256          # state records waiting for the ROS thread; beyond, dropped and counted

[ros2.joy]               # sensor_msgs/Joy on /<namespace>/joy, for input kind = "ros2"
axes = [0, 1, 4, 3, 7]   # axis index for swing, boom, arm, wrist, opening (-1: none)
scale = [0.5, 0.3, 0.4, 0.6, 0.8]  # rate at full deflection (rad/s; negative inverts)
deadman_button = 4       # held for motion
estop_button = 1         # latches the e-stop (-1: none)
reset_button = -1        # must stay -1: an e-stop reset is a local operator action
dead_zone = 0.05         # axis travel ignored around the centre

[window]                 # the operator's window: the predictive display, HUD, E-STOP
enabled = true           # opened when a display is available (or --no-window)
width = 1280
height = 720
msaa_samples = 0         # 4: anti-aliased; 1: none; 0: 4 on a GPU, 1 in software rendering
camera = "operator"      # operator, side, top, gripper or orbit:YAW,PITCH[,DIST] (keys 1-4 switch)
video_camera = "site"    # the site camera ([video]) it opens on, its video behind the robot (keys
                         # 5-9 switch); "", or a camera the run lacks: it opens on `camera`
overlay = "outline"      # over the video: "outline" (the virtual and the predicted robot as their
                         # parts' edges, the delayed robot left to the picture, which shows it) or
                         # "shaded" (translucent solids, all three) or "none" (the picture alone);
                         # the model's own view is shaded
max_fps = 60.0           # frames a second at most
nice = -10               # the window's and its software renderer's nice value where permitted (root,
                         # CAP_SYS_NICE, or the unit's LimitNICE), so that busy programs beside
                         # vcr do not starve the operator's display; otherwise 0

[video]                  # the site's cameras: video over its own RTP stream, the robot drawn over it
enabled = true           # (or --no-video)
bitrate_kbit_s = 800     # the simulated cameras' H.264 encoder's aim
temporal_layers = 2      # 2: every other frame one that no later frame is predicted from, so that
                         # losing it costs that frame alone, not the frames up to a key frame; 1: none
msaa_samples = 1         # the simulated cameras' anti-aliasing: 1 for none, or 4 (more than twice
                         # the cost in software rendering, where the window needs the CPU)
# cameras: by default a site camera looking over the work area at 15 frames/s and one on the cab
# at 7.5, both 640×480, rendered by the simulated robot. Each is a [[video.cameras]] table:
#   name = "site"; rate_hz = 15.0
#   intrinsics = { width_px = 640, height_px = 480, fx_px = 457.0, fy_px = 457.0,
#                  cx_px = 320.0, cy_px = 240.0 }
#   mount = { on = "site", eye_m = [2.6, 1.9, 1.6], target_m = [0.9, 0.2, -0.4] }  # or on = "cab"
#   sdp = "site.sdp"     # a real camera: its RTP H.264 stream as this SDP file describes it

[video.rate_control]     # the simulated cameras' bitrate from the uplink's room (docs/link.md): each
enabled = true           # packet numbered, the station's arrival reports, an estimate shared by priority;
                         # false: each encoder at bitrate_kbit_s whatever the link carries
start_kbit_s = 1500.0    # the estimate at the start, for all the cameras together,
min_kbit_s = 150.0       # its floor
max_kbit_s = 8000.0      # and its ceiling
queue_aim_ms = 25.0      # the queue it keeps under; over 1.5 times that the rate comes down
camera_min_kbit_s = 150.0  # a camera's least share: below it, fewer frames instead
camera_max_kbit_s = 800.0  # a camera's most share
priorities = {}          # a camera's weight in the share by name, e.g. { site = 2.0 } (1 if not named)

[video.fec]              # the simulated cameras' repair packets (docs/video.md): each frame's packets one
enabled = true           # Reed-Solomon block and repairs after them, so a lost packet is rebuilt without
overhead = 0.15          # a round trip or a key frame; repairs per packet of a frame (at least one)
non_reference_overhead = 0.0  # the same for a frame no later frame is predicted from (its loss costs
                         # that frame alone): 0 sends none
hold_ms = 80.0           # how long the station holds the packets behind a gap for its frame's repairs

[video.nack]             # lost packets asked for again (RTCP NACK) and sent again (RTX, RFC 4588)
enabled = true           # where a round trip fits: the simulated cameras answer; a camera whose SDP
deadline_ms = 150.0      # offers rtx is asked; the longest a frame waits for one (a longer round trip:
                         # not asked, but for a probe every 2 s)
history_ms = 1000.0      # how long a simulated camera keeps what it sent, to answer with
max_share = 0.5          # retransmitted bytes at most, as a share of the media sent (a NACK storm)

[scene]
bricks = [[1.2, 0.0, 0.0, 1.5707963267948966]]
                         # bricks on the work surface: [x_m, y_m, z_m, yaw_rad] each (base frame,
                         # y up); this one is the paper's, which the task picks up

[depth]                  # the site's depth sensor: the virtual world registered to the site
enabled = true
follow = true            # registered poses replace the configured ones (false: only reported)
listen = ""              # a real sensor's frames: the host:port to listen on; "": the simulated one

[depth.sensor]           # 320×240 at 5 Hz beyond the work area; the depth's RMS error grows with
name = "depth"           # the square of the distance: z²·disparity_sigma_px / (fx·baseline_m),
eye_m = [1.6, 2.2, -1.6] # 6 mm at 2 m, 14 mm at 3 m
target_m = [0.9, 0.0, -0.5]
rate_hz = 5.0
range_m = [0.3, 6.0]
intrinsics = { width_px = 320, height_px = 240, fx_px = 277.1281292110204, fy_px = 277.1281292110204, cx_px = 160.0, cy_px = 120.0 }
noise = { baseline_m = 0.12, disparity_sigma_px = 0.05 }   # leave out: exact depth

[depth.site]             # `vcrd depth-site` beside a real depth camera (its ROS 2 driver's topics,
to = "127.0.0.1:9466"    # on [ros2] domain_id): the daemon's [depth] listen to send the world to
max_joint_age_ms = 100.0 # a frame is registered with joints at most this far from its stamp
base_frame = "base_link" # the camera's optical frame on /tf_static is checked against [depth.sensor] from here
topics = { image = "/camera/depth/image_rect_raw", camera_info = "/camera/depth/camera_info", joint_states = "/joint_states", tf_static = "/tf_static" }

[site]                   # the simulated robot's site, where it differs from [scene]
brick_offsets = [[0.0, 0.0, 0.04, 0.05]]
                         # added to each configured brick in turn: [dx_m, dy_m, dz_m, dyaw_rad];
                         # the paper's brick lies 40 mm along itself and 3° off its place
unknown_bricks = []      # bricks only the site has: [x_m, y_m, z_m, yaw_rad]
changes = []             # during the run, each { at_s, brick, to }: brick and to move it (bricks
                         # numbered from 1: configured, then unknown, then added), brick alone
                         # removes it, to alone adds one
"#;

/// Why a configuration, or a file it names, could not be used. Each names the file or the key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("reading {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The file's text is not a configuration: the line and what was wrong.
    #[error("{path}: {why}")]
    Parse { path: PathBuf, why: String },
    /// Checked settings that disagree, in words.
    #[error("configuration: {0}")]
    Invalid(String),
    #[error("the key file {path}")]
    Key {
        path: PathBuf,
        #[source]
        source: wire::auth::KeyError,
    },
    #[error("the robot description")]
    Robot(#[from] kinematics::description::DescriptionError),
    /// A file a key names does not exist or cannot be read.
    #[error("{key} = {value:?}")]
    Named {
        key: String,
        value: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the recording folder {0} is not a directory")]
    NotDirectory(PathBuf),
    #[error("the recording folder {dir} is not writable")]
    NotWritable {
        dir: PathBuf,
        #[source]
        source: nix::Error,
    },
    /// What was being checked when a check failed.
    #[error("{what}")]
    In {
        what: String,
        #[source]
        source: Box<ConfigError>,
    },
}

impl ConfigError {
    fn within(self, what: impl Into<String>) -> Self {
        Self::In {
            what: what.into(),
            source: Box::new(self),
        }
    }
}

/// Reads a link key file: 32 raw bytes or 64 hex digits. The error names the file and never
/// shows its contents.
pub fn read_key_file(path: &Path) -> Result<wire::auth::Key, ConfigError> {
    let bytes = std::fs::read(path).map_err(|source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    wire::auth::Key::parse(&bytes).map_err(|source| ConfigError::Key {
        path: path.to_path_buf(),
        source,
    })
}

/// The robot the configuration names (`robot`), or the built-in one.
pub fn load_robot(config: &Config) -> Result<kinematics::Robot, ConfigError> {
    Ok(if config.robot.is_empty() {
        kinematics::Robot::builtin()?
    } else {
        let text = std::fs::read_to_string(&config.robot).map_err(|source| ConfigError::Read {
            path: PathBuf::from(&config.robot),
            source,
        })?;
        kinematics::Robot::from_toml_str(&text)?
    })
}

/// The configuration `vcrd run` reads without `--config`, where a package installed it.
pub const INSTALLED_CONFIG: &str = "/etc/vcr/vcrd.toml";

/// The configuration in `path`, or else the installed one where it exists, or else the
/// defaults; with the file it came from.
pub fn read(path: Option<&Path>) -> Result<(Config, Option<PathBuf>), ConfigError> {
    let path = path
        .map(Path::to_path_buf)
        .or_else(|| Some(PathBuf::from(INSTALLED_CONFIG)).filter(|p| p.exists()));
    let Some(p) = path else {
        return Ok((Config::default(), None));
    };
    let text = std::fs::read_to_string(&p).map_err(|source| ConfigError::Read {
        path: p.clone(),
        source,
    })?;
    let config = Config::from_toml(&text).map_err(|why| ConfigError::Parse {
        path: p.clone(),
        why,
    })?;
    Ok((config, Some(p)))
}

/// Checks every file the configuration names, as the daemon would need them, changing none.
pub fn check_files(config: &Config) -> Result<(), ConfigError> {
    load_robot(config).map_err(|e| e.within("the configuration's robot"))?;
    let named = |key: &str, value: &str| -> Result<(), ConfigError> {
        std::fs::metadata(value)
            .map(|_| ())
            .map_err(|source| ConfigError::Named {
                key: key.to_owned(),
                value: value.to_owned(),
                source,
            })
    };
    match config.input.kind {
        InputKind::Script => named("input.script", &config.input.script)?,
        InputKind::Scenario => named("input.scenario", &config.input.scenario)?,
        InputKind::Task if !config.input.scenario.is_empty() => {
            named("input.scenario", &config.input.scenario)?;
        }
        _ => {}
    }
    if !config.link.key_file.is_empty() {
        read_key_file(Path::new(&config.link.key_file)).map_err(|e| e.within("link.key_file"))?;
    }
    if config.live.enabled {
        for (key, value) in [
            ("live.tls_cert", &config.live.tls_cert),
            ("live.tls_key", &config.live.tls_key),
        ] {
            if !value.is_empty() {
                named(key, value)?;
            }
        }
    }
    if config.record.enabled {
        let (key, dir) = if config.record.path.is_empty() {
            ("record.dir", PathBuf::from(&config.record.dir))
        } else {
            let p = PathBuf::from(&config.record.path);
            let parent = p.parent().map(Path::to_path_buf).unwrap_or_default();
            ("record.path", parent)
        };
        writable_dir(&dir).map_err(|e| e.within(format!("{key}: {}", dir.display())))?;
    }
    Ok(())
}

/// Whether a recording could be written in `dir`: it is a writable directory, or the nearest
/// folder above it that exists is one (the recorder makes the rest).
fn writable_dir(dir: &Path) -> Result<(), ConfigError> {
    let mut at = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    while !at.exists() {
        at = match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
    }
    if !at.is_dir() {
        return Err(ConfigError::NotDirectory(at.to_path_buf()));
    }
    nix::unistd::access(at, nix::unistd::AccessFlags::W_OK).map_err(|source| {
        ConfigError::NotWritable {
            dir: at.to_path_buf(),
            source,
        }
    })
}

impl Config {
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let c: Config =
            toml::from_str(text).map_err(|e| kinematics::description::toml_error_line(text, &e))?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), String> {
        if !(self.control.rate_hz.is_finite() && (1.0..=1000.0).contains(&self.control.rate_hz)) {
            return Err(format!(
                "control.rate_hz = {} is outside [1, 1000]",
                self.control.rate_hz
            ));
        }
        if self.control.rt_priority > 99 {
            return Err(format!(
                "control.rt_priority = {} is outside [1, 99] (or 0, normal priority)",
                self.control.rt_priority
            ));
        }
        if self.control.slice_us != 0 && !(100..=100_000).contains(&self.control.slice_us) {
            return Err(format!(
                "control.slice_us = {} is outside [100, 100000] (or 0, the kernel's own)",
                self.control.slice_us
            ));
        }
        let period_us = 1e6 / self.control.rate_hz;
        let margin = self.control.spin_margin_us;
        if margin as f64 >= period_us {
            return Err(format!(
                "control.spin_margin_us = {margin} is not shorter than a tick ({period_us:.0} µs)"
            ));
        }
        self.sim.validate().map_err(|e| format!("sim.{e}"))?;
        if self.link.transport == TransportKind::Zenoh {
            self.validate_zenoh()?;
        } else if self.link.transport != TransportKind::Sim && self.link.device.is_empty() {
            return Err(format!(
                "link.device is needed for transport {:?}",
                self.link.transport
            ));
        }
        if self.link.transport != TransportKind::Sim
            && matches!(self.input.kind, InputKind::Task | InputKind::Demo)
            && !self.input.scripted_on_machine
        {
            let kind = if self.input.kind == InputKind::Task {
                "task"
            } else {
                "demo"
            };
            return Err(format!(
                "input.kind = \"{kind}\" is a scripted operator and link.transport is a real \
                 machine: choose the operator's input (gamepad, keyboard, foxglove, ros2), or set \
                 [input] scripted_on_machine = true to let the script drive it"
            ));
        }
        if self.input.kind == InputKind::Scenario && self.input.scenario.is_empty() {
            return Err("input.scenario is needed for kind = \"scenario\"".into());
        }
        self.ros2.validate()?;
        if self.input.kind == InputKind::Script && self.input.script.is_empty() {
            return Err("input.script is needed for kind = \"script\"".into());
        }
        if !(self.status.interval_s.is_finite() && self.status.interval_s > 0.0) {
            return Err("status.interval_s must be positive".into());
        }
        let d = self.predictor.nominal_one_way_delay_ms;
        if !(d.is_finite() && (0.0..=10_000.0).contains(&d)) {
            return Err("predictor.nominal_one_way_delay_ms is outside [0, 10000]".into());
        }
        if self
            .predictor
            .robot_clock_offset_us
            .is_some_and(|o| !o.is_finite())
        {
            return Err("predictor.robot_clock_offset_us must be a finite number".into());
        }
        let r = &self.record;
        if !(r.state_hz.is_finite() && (1.0..=1000.0).contains(&r.state_hz)) {
            return Err("record.state_hz is outside [1, 1000]".into());
        }
        if !(r.flush_interval_s.is_finite() && (0.05..=60.0).contains(&r.flush_interval_s)) {
            return Err("record.flush_interval_s is outside [0.05, 60]".into());
        }
        if r.queue_len == 0 {
            return Err("record.queue_len must be positive".into());
        }
        if self.input.kind == InputKind::Foxglove && !self.live.enabled {
            return Err("input.kind = \"foxglove\" needs live.enabled = true".into());
        }
        if self.scene.bricks.iter().flatten().any(|v| !v.is_finite()) {
            return Err("scene.bricks holds a number that is not finite".into());
        }
        self.site.validate()?;
        self.depth.sensor.validate()?;
        self.live.validate()?;
        self.window.validate()?;
        self.metrics.validate()?;
        self.video.validate()?;
        if self.input.kind == InputKind::Gamepad && !cfg!(feature = "gamepad") {
            return Err(GAMEPAD_NOT_BUILT.into());
        }
        self.input.keyboard.validate()?;
        self.safety.validate()
    }
}

impl Config {
    /// The fleet's machine the station drives, where it drives one (`transport = "zenoh"`).
    pub fn fleet_machine(&self) -> Option<String> {
        (self.link.transport == TransportKind::Zenoh).then(|| self.link.zenoh.machine.clone())
    }

    /// The fleet link's names, key and session, each mistake in one line.
    fn validate_zenoh(&self) -> Result<(), String> {
        let z = &self.link.zenoh;
        fleet::MachineName::new(&z.machine).map_err(|e| format!("link.zenoh.machine: {e}"))?;
        fleet::StationName::new(&z.station).map_err(|e| format!("link.zenoh.station: {e}"))?;
        if self.link.key_file.is_empty() {
            return Err(
                "link.key_file is needed for transport \"zenoh\": this station's own key \
                        for the machine, the one the machine lists for it"
                    .into(),
            );
        }
        z.check().map_err(|e| format!("link.zenoh: {e}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_printed_defaults_are_the_defaults() {
        assert_eq!(
            Config::from_toml(DEFAULT_CONFIG).unwrap(),
            Config::default()
        );
        assert_eq!(Config::from_toml("").unwrap(), Config::default());
    }

    #[test]
    fn a_fleet_links_mistakes_are_each_named() {
        let base = "[input]\nkind = \"keyboard\"\n[link]\ntransport = \"zenoh\"\n";
        let keyed = format!("{base}key_file = \"/etc/vcr/centre-1.key\"\n");
        let cases = [
            (
                format!("{keyed}[link.zenoh]\nmachine = \"site-a/exc*\"\nstation = \"c\"\n"),
                "`*`",
            ),
            (
                format!("{keyed}[link.zenoh]\nmachine = \"exc-3\"\nstation = \"c\"\n"),
                "site",
            ),
            (
                format!("{keyed}[link.zenoh]\nmachine = \"site-a/exc-3\"\n"),
                "link.zenoh.station",
            ),
            (
                format!("{base}[link.zenoh]\nmachine = \"site-a/exc-3\"\nstation = \"c\"\n"),
                "key_file",
            ),
            (
                format!(
                    "{keyed}[link.zenoh]\nmachine = \"site-a/exc-3\"\nstation = \"c\"\nconnect = [\"tcp/centre\"]\n"
                ),
                "tcp/centre",
            ),
        ];
        for (text, said) in cases {
            let e = Config::from_toml(&text).unwrap_err().to_string();
            assert!(e.contains(said), "{said}: {e}");
        }
        let good = format!(
            "{keyed}[link.zenoh]\nmachine = \"site-a/exc-3\"\nstation = \"centre-1\"\nmode = \"client\"\nconnect = [\"tcp/127.0.0.1:7447\"]\n"
        );
        assert!(Config::from_toml(&good).is_ok());
    }

    #[test]
    fn the_built_in_scripted_operators_drive_a_real_machine_only_when_told_to() {
        let real = "[link]\ntransport = \"udp\"\ndevice = \"192.0.2.7:9000\"\n";
        for kind in ["", "[input]\nkind = \"demo\"\n"] {
            let e = Config::from_toml(&format!("{real}{kind}"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("scripted_on_machine"), "{e}");
        }
        let allowed = format!("{real}[input]\nscripted_on_machine = true\n");
        assert!(Config::from_toml(&allowed).is_ok());
        let operator = format!("{real}[input]\nkind = \"keyboard\"\n");
        assert!(Config::from_toml(&operator).is_ok());
        // The simulated robot: the default task, as the README runs it.
        assert!(Config::from_toml("").is_ok());
    }

    #[test]
    fn bad_configs_say_what_is_wrong() {
        for (text, key) in [
            ("[control]\nrate_hz = 5000.0\n", "rate_hz"),
            (
                "[control]\nrate_hz = 1000.0\nspin_margin_us = 1000\n",
                "spin_margin_us",
            ),
            ("[control]\ncpu_idle = \"deep\"\n", "shallow_control_cpu"),
            ("[control]\nslice_us = 50\n", "slice_us"),
            ("[control]\nrt_priority = 100\n", "control.rt_priority"),
            (
                "[safety]\ndisplay_timeout_ms = -1.0\n",
                "safety.display_timeout_ms",
            ),
            ("[window]\nnice = 20\n", "window.nice"),
            ("[link]\ntransport = \"serial\"\n", "device"),
            ("[sim]\nloss = 2.0\n", "loss"),
            ("[safety]\nsurface_stop_m = 0.5\n", "stop"),
            ("[contol]\n", "contol"),
            ("[window]\nmsaa_samples = 3\n", "window.msaa_samples"),
            ("[video]\ntemporal_layers = 0\n", "video.temporal_layers"),
            ("[window]\nwidth = 10\n", "window"),
            ("[window]\ncamera = \"fisheye\"\n", "window.camera"),
            ("[window]\nmax_fps = nan\n", "window.max_fps"),
            (
                "[input.keyboard]\ndeadman = \"KeyQ\"\n",
                "`KeyQ` is used twice",
            ),
            (
                "[input.keyboard]\nrate_rad_s = [0.1, 0.1, -1.0, 0.1, 0.1]\n",
                "rate_rad_s",
            ),
            (
                "[predictor]\nrobot_clock_offset_us = nan\n",
                "predictor.robot_clock_offset_us",
            ),
            ("[sim]\nplant = \"hydraulic\"\n", "`hydraulic`"),
            (
                "[sim.radio.from_machine]\nkbit_s = 1000.0\nqueue_ms = 0.0\n",
                "sim.radio.from_machine: queue_ms = 0",
            ),
            (
                "[sim.radio.to_machine]\nkbit_s = 1000.0\nqueue_ms = 100.0\nchanges = [{ at_s = 1.0, kbit_s = -5.0 }]\n",
                "sim.radio.to_machine: changes[0].kbit_s = -5",
            ),
            (
                "[video.rate_control]\nmin_kbit_s = -1.0\n",
                "video.rate_control.min_kbit_s",
            ),
            ("[video.fec]\noverhead = 2.0\n", "video.fec.overhead"),
            ("[video.nack]\ndeadline_ms = 0\n", "video.nack.deadline_ms"),
        ] {
            let e = Config::from_toml(text).unwrap_err();
            assert!(e.contains(key), "{text}: {e}");
        }
    }
}
