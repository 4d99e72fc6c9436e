//! The window's event loop and its frame: winit events, egui's panels, the scene drawn by the
//! renderer into the surface, present, and the screenshot of the last presented frame.

use std::collections::BTreeSet;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::sync::mpsc::SyncSender;
use std::time::{Duration, Instant};

use control::operator::{OperatorInput, Refused};
use control::records::TickRecord;
use kinematics::Robot;
use nalgebra::Vector3;
use render::CameraName;
use render::content::Item;
use render::wgpu;
use winit::application::ApplicationHandler;
use winit::event::{ElementState, MouseButton, MouseScrollDelta, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop, EventLoopProxy};
use winit::keyboard::PhysicalKey;
use wire::{Clock as _, MonotonicClock};

use crate::frame_stats::{DisplaySummary, FrameStats};
use crate::hud::{self, HudStatus};
use crate::panels::{self, Panels};
use crate::path::PathTracker;
use crate::replay_video::ReplayVideo;
use crate::scene::Toggles;
use crate::site_view::SiteView;
use crate::station::{self, Station};
use crate::{Source, WindowError, WindowInput, WindowOptions, WindowShared};

/// Wakes the event loop (the daemon asks it to close).
#[derive(Debug)]
pub struct Wake;

type Ready = SyncSender<Result<EventLoopProxy<Wake>, WindowError>>;

struct Gpu {
    window: Arc<winit::window::Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    station: Station,
    egui_state: egui_winit::State,
    /// A copy of the last presented frame, kept only for `--screenshot`.
    last_frame: Option<wgpu::Texture>,
}

/// The camera with the operator's orbit and pan.
#[derive(Clone, Copy, Debug)]
struct CameraControl {
    name: CameraName,
    pan: Vector3<f64>,
    dragging: Option<MouseButton>,
    cursor: Option<(f64, f64)>,
}

struct App {
    robot: Robot,
    options: WindowOptions,
    source: Source,
    input: Option<WindowInput>,
    clock: MonotonicClock,
    shared: Arc<WindowShared>,
    ready: Option<Ready>,
    proxy: EventLoopProxy<Wake>,
    gpu: Option<Gpu>,
    error: Option<WindowError>,
    stats: FrameStats,
    held: BTreeSet<String>,
    /// Sends the keyboard's input at a steady rate, whatever the frame rate.
    keys: Option<KeySampler>,
    toggles: Toggles,
    camera: CameraControl,
    path: PathTracker,
    items: Vec<Item>,
    /// The close-up's, where the main view is over a camera's picture.
    close_items: Vec<Item>,
    pending_estop: bool,
    pending_reset: bool,
    next_frame: Instant,
    last_frame_at: Option<Instant>,
    fps: f64,
    last_tick: Option<TickRecord>,
    refresh_hz: Option<f64>,
    backend: &'static str,
    /// The site's cameras, where the run has any.
    site: Option<SiteView>,
}

pub(crate) fn event_loop() -> Result<EventLoop<Wake>, WindowError> {
    use winit::platform::wayland::EventLoopBuilderExtWayland;
    use winit::platform::x11::EventLoopBuilderExtX11;
    let mut b = EventLoop::<Wake>::with_user_event();
    // The window has its own thread; the main thread belongs to the daemon.
    EventLoopBuilderExtX11::with_any_thread(&mut b, true);
    EventLoopBuilderExtWayland::with_any_thread(&mut b, true);
    // Without a Wayland compositor, go straight to X11 (trying Wayland first prints errors).
    if std::env::var_os("WAYLAND_DISPLAY").is_none() && std::env::var_os("DISPLAY").is_some() {
        b.with_x11();
    }
    let no_server = ["WAYLAND_DISPLAY", "WAYLAND_SOCKET", "DISPLAY"]
        .iter()
        .all(|v| std::env::var_os(v).is_none_or(|s| s.is_empty()));
    if no_server {
        return Err(WindowError::NoDisplay(
            "neither DISPLAY nor WAYLAND_DISPLAY is set".into(),
        ));
    }
    b.build()
        .map_err(|e| WindowError::NoDisplay(without_source_place(&e.to_string())))
}

/// winit's text without the source file and line it puts before an OS error's own words
/// (`os error at /…/winit-0.30/src/…rs:123: the words`): a place in winit's code tells the
/// operator nothing.
fn without_source_place(text: &str) -> String {
    text.split_once("os error at ")
        .and_then(|(before, rest)| {
            let (place, words) = rest.split_once(": ")?;
            place.contains(".rs:").then(|| format!("{before}{words}"))
        })
        .unwrap_or_else(|| text.to_owned())
}

/// The window thread: runs the event loop until the daemon or the operator closes it.
pub fn run(
    robot: Robot,
    options: WindowOptions,
    source: Source,
    input: Option<WindowInput>,
    shared: &Arc<WindowShared>,
    ready: Ready,
) -> Result<DisplaySummary, WindowError> {
    let event_loop = match event_loop() {
        Ok(l) => l,
        Err(e) => {
            let _ = ready.send(Err(e));
            return Ok(DisplaySummary::default());
        }
    };
    let clock = input
        .as_ref()
        .map_or_else(MonotonicClock::new, |i| i.queue.clock());
    let board = match &source {
        Source::Live { video, .. } => video.clone(),
        Source::Replay { video, .. } => video.as_ref().map(ReplayVideo::board),
    };
    let site = board.map(|b| SiteView::new(b, options.video_camera.as_deref()));
    let toggles = Toggles {
        overlay: options.overlay,
        ..Toggles::default()
    };
    let mut app = App {
        site,
        camera: CameraControl {
            name: options.camera,
            pan: Vector3::zeros(),
            dragging: None,
            cursor: None,
        },
        robot,
        options,
        source,
        input,
        clock,
        shared: shared.clone(),
        ready: Some(ready),
        proxy: event_loop.create_proxy(),
        gpu: None,
        error: None,
        stats: FrameStats::default(),
        held: BTreeSet::new(),
        keys: None,
        toggles,
        path: PathTracker::default(),
        items: Vec::with_capacity(256),
        close_items: Vec::with_capacity(256),
        pending_estop: false,
        pending_reset: false,
        next_frame: Instant::now(),
        last_frame_at: None,
        fps: 0.0,
        last_tick: None,
        refresh_hz: None,
        backend: "",
    };
    app.keys = match app.input.as_ref().filter(|i| i.keyboard.is_some()) {
        Some(sink) => Some(KeySampler::start(sink.clone())?),
        None => None,
    };
    let run = event_loop.run_app(&mut app);
    if let Some(k) = app.keys.take() {
        k.stop();
    }
    if let Some(ready) = app.ready.take() {
        // The loop ended before the window opened.
        let why = app.error.take().unwrap_or_else(|| {
            WindowError::Open(
                run.err()
                    .map_or("the event loop ended".into(), |e| e.to_string()),
            )
        });
        let _ = ready.send(Err(why));
        return Ok(DisplaySummary::default());
    }
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    app.finish()
}

/// How often the keyboard's input is sent: well inside the safety's stale-input limit, which a
/// slow frame (software rendering) would otherwise break.
const KEY_PERIOD: Duration = Duration::from_millis(20);

/// The `vcr-keys` thread: sends the keyboard's current input every [`KEY_PERIOD`].
struct KeySampler {
    current: Arc<std::sync::Mutex<OperatorInput>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl KeySampler {
    fn start(sink: WindowInput) -> Result<Self, WindowError> {
        let current = Arc::new(std::sync::Mutex::new(OperatorInput::default()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let (current, stop) = (current.clone(), stop.clone());
            std::thread::Builder::new()
                .name("vcr-keys".into())
                .spawn(move || {
                    while !stop.load(Ordering::SeqCst) {
                        let input = current.lock().map(|c| *c).unwrap_or_default();
                        if let Err(Refused::Closed) = sink.queue.send(input) {
                            return;
                        }
                        std::thread::sleep(KEY_PERIOD);
                    }
                })?
        };
        Ok(Self {
            current,
            stop,
            thread,
        })
    }

    fn stop(self) {
        self.stop.store(true, Ordering::SeqCst);
        let _ = self.thread.join();
    }
}

/// A window of `title` and `size`, its surface and a renderer that presents to it, configured
/// as `surface_config` says.
pub(crate) struct Opened {
    pub(crate) window: Arc<winit::window::Window>,
    pub(crate) surface: wgpu::Surface<'static>,
    pub(crate) renderer: render::Renderer,
    pub(crate) config: wgpu::SurfaceConfiguration,
}

pub(crate) fn open_surface(
    event_loop: &ActiveEventLoop,
    title: &str,
    (width, height): (u32, u32),
    screenshot: bool,
) -> Result<Opened, WindowError> {
    let attributes = winit::window::Window::default_attributes()
        .with_title(title.to_owned())
        .with_inner_size(winit::dpi::PhysicalSize::new(width, height));
    let window = Arc::new(
        event_loop
            .create_window(attributes)
            .map_err(|e| WindowError::Open(e.to_string()))?,
    );
    let meshes = assets::Meshes::load(None).map_err(|e| WindowError::Meshes(e.to_string()))?;
    // Vulkan first (a GPU, or lavapipe), GL only where Vulkan cannot present: GL's start
    // probes for a Wayland display, which prints an error of its own without a desktop session.
    let tries = match wgpu::Backends::from_env() {
        Some(b) => vec![b],
        None => vec![wgpu::Backends::VULKAN, wgpu::Backends::GL],
    };
    let mut opened = Err(WindowError::Open("no graphics backend tried".into()));
    for backends in tries {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            display: Some(Box::new(event_loop.owned_display_handle())),
            ..render::instance_descriptor(backends)
        });
        opened = instance
            .create_surface(window.clone())
            .map_err(|e| WindowError::Open(e.to_string()))
            .and_then(|surface| {
                let renderer =
                    render::Renderer::for_surface(|n| meshes.get(n).cloned(), &instance, &surface)?;
                Ok((surface, renderer))
            });
        if opened.is_ok() {
            break;
        }
    }
    let (surface, renderer) = opened?;
    let size = window.inner_size();
    let config = surface_config(&surface, &renderer, size, screenshot)?;
    surface.configure(renderer.device(), &config);
    Ok(Opened {
        window,
        surface,
        renderer,
        config,
    })
}

fn open_gpu(event_loop: &ActiveEventLoop, options: &WindowOptions) -> Result<Gpu, WindowError> {
    let Opened {
        window,
        surface,
        renderer,
        config,
    } = open_surface(
        event_loop,
        &options.title,
        (options.width, options.height),
        options.screenshot.is_some(),
    )?;
    let max_texture = renderer.device().limits().max_texture_dimension_2d as usize;
    let station = Station::new(renderer, config.format, options.msaa_samples);
    let egui_state = egui_winit::State::new(
        station.egui_ctx.clone(),
        egui::ViewportId::ROOT,
        &window,
        Some(window.scale_factor() as f32),
        None,
        Some(max_texture),
    );
    Ok(Gpu {
        window,
        surface,
        config,
        station,
        egui_state,
        last_frame: None,
    })
}

/// A plain 8-bit format with an sRGB view where the surface offers both (the scene draws
/// through the sRGB view, egui through the plain one), else an sRGB one; vsync; copyable where
/// a screenshot is wanted.
pub(crate) fn surface_config(
    surface: &wgpu::Surface<'_>,
    renderer: &render::Renderer,
    size: winit::dpi::PhysicalSize<u32>,
    screenshot: bool,
) -> Result<wgpu::SurfaceConfiguration, WindowError> {
    let caps = surface.get_capabilities(renderer.adapter());
    let mut config = surface
        .get_default_config(renderer.adapter(), size.width.max(1), size.height.max(1))
        .ok_or_else(|| WindowError::Open("the adapter cannot present to this window".into()))?;
    let plain_with_srgb = caps.formats.iter().find(|f| {
        !f.is_srgb() && f.add_srgb_suffix() != **f && caps.formats.contains(&f.add_srgb_suffix())
    });
    if let Some(f) = plain_with_srgb {
        config.format = *f;
        config.view_formats = vec![f.add_srgb_suffix()];
    } else if let Some(f) = caps.formats.iter().find(|f| f.is_srgb()) {
        config.format = *f;
    }
    // The least queueing that does not tear: a new frame replaces one waiting (mailbox) where
    // the display has it, else vsync's queue; either way one frame in flight, not two, so that
    // what is drawn from the newest state is not held behind an older frame.
    config.present_mode = if caps.present_modes.contains(&wgpu::PresentMode::Mailbox) {
        wgpu::PresentMode::Mailbox
    } else {
        wgpu::PresentMode::AutoVsync
    };
    config.desired_maximum_frame_latency = 1;
    // The model's view starts each frame from the floor kept while the view stands still,
    // copied in (in software rendering the floor is most of a frame's work).
    if caps.usages.contains(wgpu::TextureUsages::COPY_DST) {
        config.usage |= wgpu::TextureUsages::COPY_DST;
    }
    if screenshot {
        if !caps.usages.contains(wgpu::TextureUsages::COPY_SRC) {
            return Err(WindowError::Open(
                "this display's window surface cannot be copied, so --screenshot cannot work here"
                    .into(),
            ));
        }
        config.usage |= wgpu::TextureUsages::COPY_SRC;
    }
    Ok(config)
}

impl App {
    fn keyboard(&self) -> Option<&crate::KeyboardMapping> {
        self.input.as_ref().and_then(|i| i.keyboard.as_ref())
    }

    fn key_is(&self, name: &str, what: impl Fn(&crate::KeyboardMapping) -> &String) -> bool {
        let default = crate::KeyboardMapping::default();
        what(self.keyboard().unwrap_or(&default)) == name
    }

    /// A key went down or up; `repeat` is the keyboard's autorepeat of a key held down, which
    /// keeps it held (after a focus change let go of every key) but acts on no edge.
    fn on_key(&mut self, name: String, pressed: bool, repeat: bool) {
        if !pressed {
            self.held.remove(&name);
            return;
        }
        if repeat {
            self.held.insert(name);
            return;
        }
        if self.key_is(&name, |m| &m.estop) {
            self.pending_estop = true;
        } else if self.key_is(&name, |m| &m.reset) {
            self.pending_reset = true;
        }
        let camera = match name.as_str() {
            "Digit1" => Some(CameraName::Operator),
            "Digit2" => Some(CameraName::Side),
            "Digit3" => Some(CameraName::Top),
            "Digit4" => Some(CameraName::Gripper),
            _ => None,
        };
        if let Some(c) = camera {
            self.camera.name = c;
            self.camera.pan = Vector3::zeros();
            if let Some(site) = &mut self.site {
                site.selected = None;
            }
        }
        // 5 to 9: the site cameras, in their order.
        let site_key = name
            .strip_prefix("Digit")
            .and_then(|d| d.parse::<usize>().ok())
            .filter(|d| (5..=9).contains(d));
        if let (Some(d), Some(site)) = (site_key, &mut self.site)
            && d - 5 < site.names().len()
        {
            site.selected = Some(d - 5);
        }
        self.held.insert(name);
    }

    /// E-STOP and reset go into the daemon's input queue like every other input, and so
    /// through safety, as soon as the key or button is seen; a full queue keeps them for the
    /// next try. The held keys go to the keyboard sampler, which sends them at its own rate.
    fn send_input(&mut self) {
        let Some(sink) = &self.input else {
            self.pending_estop = false;
            self.pending_reset = false;
            return;
        };
        let send = |i: OperatorInput| sink.queue.send(i).is_ok();
        if self.pending_estop {
            self.pending_estop = !send(OperatorInput {
                estop: true,
                ..OperatorInput::default()
            });
        }
        if self.pending_reset && !self.pending_estop {
            self.pending_reset = !send(OperatorInput {
                reset: true,
                ..OperatorInput::default()
            });
        }
        if let (Some(m), Some(k)) = (&sink.keyboard, &self.keys)
            && let Ok(mut current) = k.current.lock()
        {
            *current = m.input(&self.held);
        }
    }

    /// The tick to draw and the oldest input it is the first frame to show.
    fn state(&mut self, dt_s: f64) -> (Option<TickRecord>, Option<u64>, HudStatus) {
        match &mut self.source {
            Source::Live {
                handoff, status, ..
            } => {
                let status = status.lock().map(|s| s.clone()).unwrap_or_default();
                match handoff.take() {
                    Some(h) => {
                        self.last_tick = Some(h.tick);
                        if let Some(site) = &mut self.site {
                            site.observe(&h.tick);
                        }
                        (Some(h.tick), h.oldest_new_input_us, status)
                    }
                    None => (self.last_tick, None, status),
                }
            }
            Source::Replay { timeline, video } => {
                timeline.advance(dt_s);
                if let Some(v) = video {
                    v.show(timeline.current().t_us, self.clock.now_us());
                }
                (Some(*timeline.current()), None, HudStatus::default())
            }
        }
    }

    fn view(&self, name: CameraName, tick: Option<&TickRecord>) -> render::camera::CameraView {
        station::camera_view(&self.robot, name, self.camera.pan, tick)
    }

    /// The surface's next image (None inside where there is no surface yet); None where the
    /// frame is skipped: the surface was outdated (it is configured again) or not ready.
    fn next_image(&mut self) -> Option<Option<wgpu::SurfaceTexture>> {
        let Some(gpu) = self.gpu.as_mut() else {
            return Some(None);
        };
        match gpu.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => Some(Some(t)),
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                gpu.surface
                    .configure(gpu.station.renderer.device(), &gpu.config);
                None
            }
            _ => None,
        }
    }

    /// The selected site camera's shot, its picture uploaded behind the scene.
    fn site_shot(&mut self) -> Option<crate::site_view::SiteShot> {
        let (Some(site), Some(gpu)) = (&mut self.site, &mut self.gpu) else {
            return None;
        };
        let shot = site.shot(&mut gpu.station.renderer);
        // Over a picture there is no floor for the model's shadows to fall on (the picture
        // has the machine's own): the shadow pass would be work for nothing.
        gpu.station.renderer.set_shadows(shot.is_none());
        shot
    }

    fn frame(&mut self) -> Result<(), WindowError> {
        let start_us = self.clock.now_us();
        let dt_s = self.frame_started();
        // The surface's next image first: where presentation holds the frame back, it is
        // held before the state is sampled, not after, so that the frame shows the newest.
        let Some(surface_texture) = self.next_image() else {
            return Ok(());
        };
        self.send_input();
        let (tick, input_us, status) = self.state(dt_s);
        let sampled_us = self.clock.now_us();
        let lines = self.hud_lines(tick.as_ref(), &status);
        let pan = self.camera.pan;
        let shot = self.site_shot();
        let frame = station::build_frame(
            &self.robot,
            tick.as_ref(),
            &mut self.path,
            self.toggles,
            &self.options.safety,
            self.camera.name,
            pan,
            shot.as_ref(),
            (&mut self.items, &mut self.close_items),
        );
        let live = matches!(self.source, Source::Live { .. });
        let (Some(gpu), Some(surface_texture)) = (self.gpu.as_mut(), surface_texture) else {
            return Ok(());
        };
        let raw = gpu.egui_state.take_egui_input(&gpu.window);
        let mut camera = self.camera.name;
        let mut timeline = match &mut self.source {
            Source::Replay { timeline, .. } => Some(timeline),
            Source::Live { .. } => None,
        };
        let mut actions = panels::Actions::default();
        let device = gpu.station.renderer.device().clone();
        let mut encoder = device.create_command_encoder(&Default::default());
        let toggles = &mut self.toggles;
        let fps = self.fps;
        let pattern = self.input.as_ref().and_then(|i| i.pattern.as_ref());
        let site_cameras = self.site.as_ref().map_or(&[][..], SiteView::names);
        let mut site_camera = self.site.as_ref().and_then(|s| s.selected);
        let platform = gpu.station.draw(
            &mut encoder,
            &surface_texture.texture,
            raw,
            &frame,
            |ctx, close_up| {
                actions = panels::draw(
                    ctx,
                    Panels {
                        lines: &lines,
                        estop_latched: tick.is_some_and(|t| t.estop_latched),
                        fps,
                        toggles,
                        camera: &mut camera,
                        close_up: Some(close_up),
                        timeline: timeline.as_deref_mut(),
                        live,
                        pattern,
                        site_cameras,
                        site_camera: &mut site_camera,
                    },
                );
            },
        )?;
        gpu.egui_state.handle_platform_output(&gpu.window, platform);
        if camera != self.camera.name {
            self.camera.name = camera;
            self.camera.pan = Vector3::zeros();
        }
        if let Some(site) = &mut self.site {
            site.selected = site_camera;
        }
        self.pending_estop |= actions.estop;
        self.pending_reset |= actions.reset;
        if self.options.screenshot.is_some() {
            copy_last_frame(gpu, &mut encoder, &surface_texture.texture);
        }
        let queue = gpu.station.renderer.queue().clone();
        queue.submit([encoder.finish()]);
        gpu.window.pre_present_notify();
        queue.present(surface_texture);
        self.presented(start_us, sampled_us, input_us);
        Ok(())
    }

    /// A frame begins: the time since the last one, and the frame rate smoothed over it.
    fn frame_started(&mut self) -> f64 {
        let started = Instant::now();
        let dt_s = self
            .last_frame_at
            .map_or(0.0, |t| started.duration_since(t).as_secs_f64());
        self.last_frame_at = Some(started);
        if dt_s > 0.0 {
            self.fps = if self.fps == 0.0 {
                1.0 / dt_s
            } else {
                0.9 * self.fps + 0.1 / dt_s
            };
        }
        dt_s
    }

    /// A frame was presented: its figures, and the instant, to those who wait for it (the
    /// site's cameras' ages, the control thread's display watchdog, the status line).
    fn presented(&mut self, start_us: u64, sampled_us: u64, input_us: Option<u64>) {
        let present_us = self.clock.now_us();
        let times = crate::frame_stats::FrameTimes {
            start_us,
            sampled_us,
            present_us,
        };
        self.stats.presented(times, input_us);
        if let Some(site) = &mut self.site {
            site.presented(present_us);
        }
        if let Source::Live { handoff, .. } = &self.source {
            handoff.presented(present_us);
        }
        if let Ok(mut r) = self.shared.recent.lock() {
            r.fps = self.fps;
            if let Some(i) = input_us {
                r.input_to_photon_ms = Some(present_us.saturating_sub(i) as f64 * 1e-3);
            }
        }
    }

    /// The HUD's lines; a replay says only what a recording shows.
    fn hud_lines(&self, tick: Option<&TickRecord>, status: &HudStatus) -> Vec<hud::Line> {
        let mut lines = hud::lines(tick, status);
        if let Some(site) = &self.site {
            lines.extend(site.lines(self.clock.now_us()));
        }
        if let Source::Replay { timeline: t, .. } = &self.source {
            lines.retain(|l| matches!(l.label, "link" | "grasp"));
            lines.insert(
                0,
                hud::Line {
                    label: "replay",
                    value: format!("{:.1} s of {:.1} s", t.position_s(), t.duration_s()),
                    level: hud::LineLevel::Ok,
                },
            );
        }
        lines
    }

    fn on_mouse(&mut self, event: &WindowEvent) {
        match event {
            WindowEvent::MouseInput { state, button, .. } => {
                self.camera.dragging = (*state == ElementState::Pressed).then_some(*button);
            }
            WindowEvent::CursorMoved { position, .. } => {
                let now = (position.x, position.y);
                if let (Some(button), Some(last)) = (self.camera.dragging, self.camera.cursor) {
                    self.drag(button, now.0 - last.0, now.1 - last.1);
                }
                self.camera.cursor = Some(now);
            }
            WindowEvent::MouseWheel { delta, .. } => {
                let lines = match delta {
                    MouseScrollDelta::LineDelta(_, y) => f64::from(*y),
                    MouseScrollDelta::PixelDelta(p) => p.y / 40.0,
                };
                let (yaw, pitch, distance) = self.orbit();
                self.camera.name = CameraName::Orbit {
                    yaw_deg: yaw,
                    pitch_deg: pitch,
                    distance_m: (distance * 0.9f64.powf(lines)).clamp(0.5, 20.0),
                };
            }
            _ => {}
        }
    }

    /// The orbit the camera is on, or the default one when it is on a fixed camera.
    fn orbit(&self) -> (f64, f64, f64) {
        match self.camera.name {
            CameraName::Orbit {
                yaw_deg,
                pitch_deg,
                distance_m,
            } => (yaw_deg, pitch_deg, distance_m),
            _ => (35.0, 25.0, 3.6),
        }
    }

    /// Left drag orbits, right or middle drag pans.
    fn drag(&mut self, button: MouseButton, dx: f64, dy: f64) {
        let (yaw, pitch, distance) = self.orbit();
        if button == MouseButton::Left {
            self.camera.name = CameraName::Orbit {
                yaw_deg: yaw - dx * 0.3,
                pitch_deg: (pitch + dy * 0.3).clamp(-89.0, 89.0),
                distance_m: distance,
            };
            return;
        }
        let v = self.view(self.camera.name, self.last_tick.as_ref());
        let forward = (v.target - v.eye).normalize();
        let right = forward.cross(&v.up).normalize();
        let up = right.cross(&forward);
        let scale = (v.target - v.eye).norm() * 0.0015;
        self.camera.pan += (-right * dx + up * dy) * scale;
    }

    fn finish(self) -> Result<DisplaySummary, WindowError> {
        let mut summary = self.stats.summary();
        summary.refresh_hz = self.refresh_hz;
        summary.video_age_ms = self.site.as_ref().and_then(SiteView::age_ms);
        summary.backend = self.backend.to_owned();
        if let Some(gpu) = &self.gpu {
            summary.adapter = gpu.station.renderer.adapter_info().name.clone();
            summary.present_mode = format!("{:?}", gpu.config.present_mode);
            summary.size = [gpu.config.width, gpu.config.height];
            summary.msaa_samples = gpu.station.samples;
        }
        if let (Some(path), Some(mut gpu)) = (&self.options.screenshot, self.gpu) {
            let failed = |why: String| WindowError::Screenshot {
                path: path.display().to_string(),
                why,
            };
            let texture = gpu
                .last_frame
                .take()
                .ok_or_else(|| failed("no frame was presented".into()))?;
            let png = gpu
                .station
                .renderer
                .read_back(&texture)
                .map_err(|e| failed(e.to_string()))?
                .to_png()
                .map_err(|e| failed(e.to_string()))?;
            std::fs::write(path, png).map_err(|e| failed(e.to_string()))?;
            summary.screenshot = Some(path.display().to_string());
        }
        Ok(summary)
    }
}

fn copy_last_frame(gpu: &mut Gpu, encoder: &mut wgpu::CommandEncoder, frame: &wgpu::Texture) {
    let fits = gpu
        .last_frame
        .as_ref()
        .is_some_and(|t| t.size() == frame.size() && t.format() == frame.format());
    if !fits {
        gpu.last_frame = Some(gpu.station.renderer.device().create_texture(
            &wgpu::TextureDescriptor {
                label: Some("last frame"),
                size: frame.size(),
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: frame.format(),
                usage: wgpu::TextureUsages::COPY_DST | wgpu::TextureUsages::COPY_SRC,
                view_formats: &[],
            },
        ));
    }
    if let Some(last) = &gpu.last_frame {
        encoder.copy_texture_to_texture(frame.as_image_copy(), last.as_image_copy(), frame.size());
    }
}

impl ApplicationHandler<Wake> for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gpu.is_some() {
            return;
        }
        match open_gpu(event_loop, &self.options) {
            Ok(gpu) => {
                use winit::platform::wayland::ActiveEventLoopExtWayland as _;
                self.backend = if event_loop.is_wayland() {
                    "wayland"
                } else {
                    "x11"
                };
                self.refresh_hz = gpu
                    .window
                    .current_monitor()
                    .and_then(|m| m.refresh_rate_millihertz())
                    .map(|mhz| f64::from(mhz) / 1000.0);
                self.gpu = Some(gpu);
                if let Err(e) = self.frame() {
                    self.error = Some(e);
                    event_loop.exit();
                    return;
                }
                if let Some(ready) = self.ready.take() {
                    let _ = ready.send(Ok(self.proxy.clone()));
                }
            }
            Err(e) => {
                self.error = Some(e);
                event_loop.exit();
            }
        }
    }

    fn user_event(&mut self, event_loop: &ActiveEventLoop, _: Wake) {
        if self.shared.stop.load(Ordering::SeqCst) {
            event_loop.exit();
        }
    }

    fn window_event(
        &mut self,
        event_loop: &ActiveEventLoop,
        _: winit::window::WindowId,
        event: WindowEvent,
    ) {
        let Some(gpu) = self.gpu.as_mut() else {
            return;
        };
        let response = gpu.egui_state.on_window_event(&gpu.window, &event);
        match &event {
            WindowEvent::CloseRequested => {
                self.shared.closed.store(true, Ordering::SeqCst);
                event_loop.exit();
            }
            WindowEvent::Resized(size) if size.width > 0 && size.height > 0 => {
                gpu.config.width = size.width;
                gpu.config.height = size.height;
                gpu.surface
                    .configure(gpu.station.renderer.device(), &gpu.config);
            }
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.frame() {
                    self.error = Some(e);
                    event_loop.exit();
                }
            }
            WindowEvent::KeyboardInput { event: key, .. } if !response.consumed => {
                if let PhysicalKey::Code(code) = key.physical_key {
                    let pressed = key.state == ElementState::Pressed;
                    self.on_key(format!("{code:?}"), pressed, key.repeat);
                    self.send_input();
                }
            }
            WindowEvent::Focused(false) => {
                // Keys released while the window had no focus never arrive: let go of all.
                self.held.clear();
                self.send_input();
            }
            WindowEvent::MouseInput { .. }
            | WindowEvent::CursorMoved { .. }
            | WindowEvent::MouseWheel { .. } => {
                let over_panel = gpu.station.egui_ctx.egui_wants_pointer_input();
                if !over_panel || matches!(event, WindowEvent::CursorMoved { .. }) {
                    self.on_mouse(&event);
                }
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if self.shared.stop.load(Ordering::SeqCst) {
            event_loop.exit();
            return;
        }
        let now = Instant::now();
        if now >= self.next_frame {
            let period = Duration::from_secs_f64(1.0 / self.options.max_fps.max(1.0));
            self.next_frame = (self.next_frame + period).max(now);
            if let Some(gpu) = &self.gpu {
                gpu.window.request_redraw();
            }
        }
        event_loop.set_control_flow(ControlFlow::WaitUntil(self.next_frame));
    }
}

#[cfg(test)]
mod tests {
    use super::without_source_place;

    #[test]
    fn an_os_error_loses_the_place_in_winits_code_and_keeps_its_words() {
        let text = "os error at /root/.cargo/registry/src/index.crates.io-1949cf8c6b5b557f/\
                    winit-0.30.13/src/platform_impl/linux/mod.rs:765: neither WAYLAND_DISPLAY \
                    nor WAYLAND_SOCKET nor DISPLAY is set.";
        assert_eq!(
            without_source_place(text),
            "neither WAYLAND_DISPLAY nor WAYLAND_SOCKET nor DISPLAY is set."
        );
        assert_eq!(without_source_place("the words"), "the words");
        // Not a place: kept as it is.
        assert_eq!(
            without_source_place("os error at startup: refused"),
            "os error at startup: refused"
        );
    }
}
