//! The operator station: the predictive display in a native window on its own thread
//! (`vcr-window`). The scene comes from the `render` crate's renderer drawing into the window's
//! surface; egui draws the HUD and panels over it. It reads the control loop's newest tick
//! through a latest-value handoff, so it never blocks or slows the control thread, and sends
//! E-STOP and keyboard input into the same queue, and so the same safety path, as every other
//! input. A recording plays in the same window with a timeline. The operations centre's fleet
//! board is a window of its own (`fleet_board`).

mod app;
pub mod fleet_board;
pub mod frame_stats;
pub mod hud;
pub mod keyboard;
mod panels;
pub mod path;
pub mod replay_video;
pub mod scene;
pub mod site_view;
pub mod station;
pub mod timeline;

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use control::records::DisplayHandoff;
use control::safety::SafetyConfig;
use kinematics::Robot;
use render::CameraName;

pub use frame_stats::DisplaySummary;
pub use keyboard::KeyboardMapping;
pub use station::Offscreen;

/// Why the window cannot run.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    /// No display server to open a window on (neither `WAYLAND_DISPLAY` nor `DISPLAY` works).
    #[error("no display: {0}")]
    NoDisplay(String),
    #[error("the window could not be opened: {0}")]
    Open(String),
    #[error("the window's graphics: {0}")]
    Render(#[from] render::RenderError),
    #[error("the window's meshes: {0}")]
    Meshes(String),
    #[error("starting the window thread: {0}")]
    Thread(#[from] std::io::Error),
    #[error("writing the screenshot {path}: {why}")]
    Screenshot { path: String, why: String },
    #[error("the window thread stopped unexpectedly")]
    Panicked,
}

/// The `[window]` configuration.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindowConfig {
    /// Open the window when a display is available.
    pub enabled: bool,
    pub width: u32,
    pub height: u32,
    pub msaa_samples: u32,
    /// operator, side, top, gripper or orbit:YAW,PITCH[,DIST].
    pub camera: String,
    /// The site camera ([video]) the window opens on, its video behind the robot; empty, or
    /// a camera the run does not have: it opens on `camera`.
    pub video_camera: String,
    /// How the virtual and the predicted robot are drawn over a camera's picture.
    pub overlay: OverlayStyle,
    pub max_fps: f64,
    /// The nice value the daemon gives the window's thread (and the renderer's threads it
    /// starts) where permitted: -20 to 19.
    pub nice: i32,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            width: 1280,
            height: 720,
            msaa_samples: 0,
            camera: "operator".into(),
            video_camera: "site".into(),
            overlay: OverlayStyle::Outline,
            max_fps: 60.0,
            nice: -10,
        }
    }
}

impl WindowConfig {
    pub fn validate(&self) -> Result<(), String> {
        if !(64..=8192).contains(&self.width) || !(64..=8192).contains(&self.height) {
            return Err(format!(
                "window: {}×{} is outside 64..=8192",
                self.width, self.height
            ));
        }
        if ![0, 1, 4].contains(&self.msaa_samples) {
            return Err("window.msaa_samples must be 0 (by the adapter), 1 or 4".into());
        }
        if !(self.max_fps.is_finite() && (1.0..=1000.0).contains(&self.max_fps)) {
            return Err("window.max_fps is outside [1, 1000]".into());
        }
        if !(-20..=19).contains(&self.nice) {
            return Err(format!("window.nice = {} is outside [-20, 19]", self.nice));
        }
        self.camera
            .parse::<CameraName>()
            .map(|_| ())
            .map_err(|e| format!("window.camera: {e}"))
    }

    /// The options for a window with this configuration.
    pub fn options(
        &self,
        title: String,
        safety: SafetyConfig,
        screenshot: Option<PathBuf>,
    ) -> WindowOptions {
        WindowOptions {
            title,
            width: self.width,
            height: self.height,
            msaa_samples: self.msaa_samples,
            camera: self.camera.parse().unwrap_or(CameraName::Operator),
            video_camera: (!self.video_camera.is_empty()).then(|| self.video_camera.clone()),
            overlay: self.overlay,
            max_fps: self.max_fps,
            screenshot,
            safety,
            nice: self.nice,
            thread_setup: None,
        }
    }
}

/// How the virtual and the predicted robot are drawn over a camera's picture.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OverlayStyle {
    /// Their parts' feature edges as lines, and the delayed robot not at all (the picture
    /// shows it): the picture stays readable.
    #[default]
    Outline,
    /// Translucent solids, the delayed robot among them, as over the model's own view.
    Shaded,
    /// Nothing: the picture alone.
    None,
}

/// How the window looks.
#[derive(Clone, Debug)]
pub struct WindowOptions {
    pub title: String,
    pub width: u32,
    pub height: u32,
    /// 4 for an anti-aliased scene, 1 for none, 0 to choose by the adapter: 4 on a GPU, 1 in
    /// software, where 4× MSAA more than doubles the scene's cost (the `render` benches).
    pub msaa_samples: u32,
    pub camera: CameraName,
    /// The site camera to open on, where the run has it.
    pub video_camera: Option<String>,
    pub overlay: OverlayStyle,
    /// Frames a second at most (a GPU's vsync may hold it lower).
    pub max_fps: f64,
    /// Where to write the last presented frame as PNG when the window closes.
    pub screenshot: Option<PathBuf>,
    /// The guard's distances, for the clearance cues.
    pub safety: SafetyConfig,
    /// Run first on the window's thread with `nice`, before any graphics thread is started
    /// from it (the daemon sets its priority there).
    pub thread_setup: Option<fn(i32)>,
    /// The nice value `thread_setup` is asked to give the window's thread.
    pub nice: i32,
}

/// What the window shows.
#[derive(Debug)]
pub enum Source {
    /// The running daemon: its newest tick, and its status once a second.
    Live {
        handoff: DisplayHandoff,
        status: hud::StatusSlot,
        /// The site cameras' pictures, where the run has any.
        video: Option<video::board::Board>,
    },
    /// A recording, with a timeline, and its cameras' video where it has any.
    Replay {
        timeline: timeline::Timeline,
        video: Option<replay_video::ReplayVideo>,
    },
}

/// Where the window's E-STOP and keyboard input go (the daemon's input queue), and what the
/// window offers of the input.
#[derive(Clone, Debug)]
pub struct WindowInput {
    pub queue: control::operator::InputQueue,
    /// Drive the machine from the keyboard (`input.kind = "keyboard"`).
    pub keyboard: Option<KeyboardMapping>,
    /// The sticks' pattern, where the input has sticks: shown, and changed from the panel.
    pub pattern: Option<control::pattern::PatternSwitch>,
}

#[derive(Debug, Default)]
struct WindowShared {
    /// The daemon asks the window to close.
    stop: AtomicBool,
    /// The operator closed the window.
    closed: AtomicBool,
    /// The last second's figures, for the daemon's status line.
    recent: std::sync::Mutex<Recent>,
}

/// The window's recent frame rate and input-to-photon latency, for the status line.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Recent {
    pub fps: f64,
    /// The newest input-to-photon sample.
    pub input_to_photon_ms: Option<f64>,
}

/// The running window.
#[derive(Debug)]
pub struct Window {
    shared: Arc<WindowShared>,
    proxy: winit::event_loop::EventLoopProxy<app::Wake>,
    thread: std::thread::JoinHandle<Result<DisplaySummary, WindowError>>,
}

/// Opens the window on its own thread; returns once it shows its first frame, or why it
/// cannot (no display, no graphics adapter).
pub fn start(
    robot: Robot,
    options: WindowOptions,
    source: Source,
    input: Option<WindowInput>,
) -> Result<Window, WindowError> {
    let shared = Arc::new(WindowShared::default());
    let (ready_tx, ready_rx) = std::sync::mpsc::sync_channel(1);
    let thread = {
        let shared = shared.clone();
        std::thread::Builder::new()
            .name("vcr-window".into())
            .spawn(move || {
                if let Some(setup) = options.thread_setup {
                    setup(options.nice);
                }
                app::run(robot, options, source, input, &shared, ready_tx)
            })?
    };
    match ready_rx.recv() {
        Ok(Ok(proxy)) => Ok(Window {
            shared,
            proxy,
            thread,
        }),
        Ok(Err(e)) => {
            let _ = thread.join();
            Err(e)
        }
        Err(_) => Err(match thread.join() {
            Ok(Err(e)) => e,
            _ => WindowError::Panicked,
        }),
    }
}

impl Window {
    /// Whether the operator closed the window (the daemon then stops, as on SIGINT).
    pub fn closed(&self) -> bool {
        self.shared.closed.load(Ordering::SeqCst)
    }

    /// Its frame rate and latest input-to-photon latency.
    pub fn recent(&self) -> Recent {
        self.shared.recent.lock().map(|r| *r).unwrap_or_default()
    }

    /// Waits for the window to be closed by the operator (a replay).
    pub fn wait(self) -> Result<DisplaySummary, WindowError> {
        self.thread.join().map_err(|_| WindowError::Panicked)?
    }

    /// Closes the window, writes the screenshot if one was asked for, and says what it measured.
    pub fn stop(self) -> Result<DisplaySummary, WindowError> {
        self.shared.stop.store(true, Ordering::SeqCst);
        let _ = self.proxy.send_event(app::Wake);
        self.wait()
    }
}
