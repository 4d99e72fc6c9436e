//! The operations centre's fleet board (`vcrd fleet --window`): a window of its own with one
//! row a machine — machine, site, state, holder, link delay, telemetry's age — its state on a
//! badge in the tone that says what it asks of the person watching (moving, ready, alarm,
//! absent), redrawn from whatever the survey last found, four times a second. It shows; it
//! drives nothing.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use egui::{Color32, RichText};
use fleet::board::{BoardRow, Tone};
use render::wgpu;
use winit::application::ApplicationHandler;
use winit::event::WindowEvent;
use winit::event_loop::{ActiveEventLoop, ControlFlow};

use crate::WindowError;
use crate::app::{Opened, Wake};

/// What the board shows: the survey's latest rows, when it came, and why the last one failed.
#[derive(Clone, Debug, Default)]
pub struct FleetShown {
    pub rows: Vec<BoardRow>,
    pub surveyed: Option<Instant>,
    pub error: Option<String>,
}

/// Where the survey leaves what the board shows.
pub type FleetSlot = Arc<Mutex<FleetShown>>;

/// The board's window.
#[derive(Clone, Debug)]
pub struct BoardOptions {
    pub title: String,
    pub width: u32,
    pub height: u32,
}

/// What the board did, for the command's summary.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct BoardSummary {
    pub frames: u64,
    pub adapter: String,
    /// Closed by the person watching (not by the caller's stop).
    pub closed: bool,
}

/// The cells' text: brighter than egui's dark theme's grey, for a room's far side.
const TEXT: Color32 = Color32::from_gray(235);

/// How often the board is drawn again.
const REDRAW: Duration = Duration::from_millis(250);

/// The badges' fills, one a tone: bright enough to read across a control room, and told
/// apart by people who cannot tell red from green (the alarm is also the only warm one).
pub fn tone_colour(tone: Tone) -> [u8; 3] {
    match tone {
        Tone::Moving => [40, 200, 120],
        Tone::Ready => [70, 140, 230],
        Tone::Alarm => [235, 90, 40],
        Tone::Absent => [110, 110, 110],
    }
}

struct BoardGpu {
    opened: Opened,
    painter: render::ui::Painter,
    egui_state: egui_winit::State,
}

struct FleetWindow {
    options: BoardOptions,
    slot: FleetSlot,
    stop: Arc<AtomicBool>,
    ctx: egui::Context,
    gpu: Option<BoardGpu>,
    error: Option<WindowError>,
    summary: BoardSummary,
    next_draw: Instant,
}

/// Runs the board on this thread until the window is closed or `stop` is set.
pub fn run(
    options: BoardOptions,
    slot: FleetSlot,
    stop: Arc<AtomicBool>,
) -> Result<BoardSummary, WindowError> {
    let event_loop = crate::app::event_loop()?;
    let mut board = FleetWindow {
        options,
        slot,
        stop,
        ctx: crate::station::egui_context(),
        gpu: None,
        error: None,
        summary: BoardSummary::default(),
        next_draw: Instant::now(),
    };
    event_loop
        .run_app(&mut board)
        .map_err(|e| WindowError::Open(e.to_string()))?;
    match board.error {
        Some(e) => Err(e),
        None => Ok(board.summary),
    }
}

impl FleetWindow {
    fn open(&mut self, event_loop: &ActiveEventLoop) -> Result<(), WindowError> {
        let size = (self.options.width, self.options.height);
        let opened = crate::app::open_surface(event_loop, &self.options.title, size, false)?;
        let device = opened.renderer.device();
        let painter = render::ui::Painter::new(device, opened.config.format);
        let egui_state = egui_winit::State::new(
            self.ctx.clone(),
            egui::ViewportId::ROOT,
            &opened.window,
            Some(opened.window.scale_factor() as f32),
            None,
            Some(device.limits().max_texture_dimension_2d as usize),
        );
        self.summary.adapter = opened.renderer.adapter_info().name.clone();
        self.gpu = Some(BoardGpu {
            opened,
            painter,
            egui_state,
        });
        Ok(())
    }

    fn frame(&mut self) {
        let Some(gpu) = self.gpu.as_mut() else {
            return;
        };
        let o = &gpu.opened;
        let texture = match o.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(t)
            | wgpu::CurrentSurfaceTexture::Suboptimal(t) => t,
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                o.surface.configure(o.renderer.device(), &o.config);
                return;
            }
            _ => return,
        };
        let shown = self.slot.lock().map(|s| s.clone()).unwrap_or_default();
        let raw = gpu.egui_state.take_egui_input(&o.window);
        let mut out = self.ctx.run_pass(raw, |ctx| draw(ctx, &shown));
        let jobs = self
            .ctx
            .tessellate(std::mem::take(&mut out.shapes), out.pixels_per_point);
        let (device, queue) = (o.renderer.device(), o.renderer.queue());
        gpu.painter
            .update_textures(device, queue, std::mem::take(&mut out.textures_delta));
        let size = [texture.texture.width(), texture.texture.height()];
        let prepared = gpu
            .painter
            .prepare(device, queue, &jobs, size, out.pixels_per_point);
        let view = texture.texture.create_view(&wgpu::TextureViewDescriptor {
            format: Some(o.config.format),
            ..Default::default()
        });
        let mut encoder = device.create_command_encoder(&Default::default());
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("fleet board"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &view,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        gpu.painter.paint(&mut pass, &prepared);
        drop(pass);
        queue.submit([encoder.finish()]);
        gpu.egui_state
            .handle_platform_output(&o.window, out.platform_output);
        o.window.pre_present_notify();
        queue.present(texture);
        self.summary.frames += 1;
    }
}

/// The board itself: a heading with the survey's age (or why it failed), then the table.
fn draw(ctx: &egui::Context, shown: &FleetShown) {
    egui::Area::new(egui::Id::unique("fleet board"))
        .fixed_pos(egui::pos2(24.0, 18.0))
        .show(ctx, |ui| {
            ui.heading(RichText::new("vcr fleet").size(26.0));
            let age = shown.surveyed.map_or("not surveyed yet".to_owned(), |t| {
                format!("surveyed {:.1} s ago", t.elapsed().as_secs_f64())
            });
            let line = match &shown.error {
                Some(e) => {
                    RichText::new(format!("{age} — {e}")).color(Color32::from_rgb(235, 90, 40))
                }
                None => RichText::new(format!("{} machines, {age}", shown.rows.len())),
            };
            ui.label(line.size(16.0));
            ui.add_space(12.0);
            egui::Grid::new("fleet")
                .num_columns(fleet::announce::COLUMNS.len())
                .spacing([28.0, 10.0])
                .striped(true)
                .show(ui, |ui| {
                    for c in fleet::announce::COLUMNS {
                        ui.label(RichText::new(c).size(14.0).strong());
                    }
                    ui.end_row();
                    for row in &shown.rows {
                        draw_row(ui, row);
                        ui.end_row();
                    }
                });
        });
}

fn draw_row(ui: &mut egui::Ui, row: &BoardRow) {
    for (c, cell) in row.cells.iter().enumerate() {
        if c == 2 {
            let [r, g, b] = tone_colour(row.tone);
            egui::Frame::NONE
                .fill(Color32::from_rgb(r, g, b))
                .corner_radius(6.0)
                .inner_margin(egui::Margin::symmetric(14, 6))
                .show(ui, |ui| {
                    ui.label(
                        RichText::new(cell)
                            .size(18.0)
                            .color(Color32::BLACK)
                            .strong(),
                    );
                });
        } else {
            ui.label(RichText::new(cell).size(18.0).color(TEXT));
        }
    }
}

impl ApplicationHandler<Wake> for FleetWindow {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gpu.is_some() {
            return;
        }
        if let Err(e) = self.open(event_loop) {
            self.error = Some(e);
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
        let _ = gpu.egui_state.on_window_event(&gpu.opened.window, &event);
        match &event {
            WindowEvent::CloseRequested => {
                self.summary.closed = true;
                event_loop.exit();
            }
            WindowEvent::Resized(size) if size.width > 0 && size.height > 0 => {
                let o = &mut gpu.opened;
                o.config.width = size.width;
                o.config.height = size.height;
                o.surface.configure(o.renderer.device(), &o.config);
            }
            WindowEvent::RedrawRequested => self.frame(),
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if self.stop.load(Ordering::SeqCst) {
            event_loop.exit();
            return;
        }
        let now = Instant::now();
        if now >= self.next_draw {
            if let Some(gpu) = &self.gpu {
                gpu.opened.window.request_redraw();
            }
            self.next_draw = now + REDRAW;
        }
        event_loop.set_control_flow(ControlFlow::WaitUntil(self.next_draw));
    }
}
