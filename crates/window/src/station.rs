//! One frame of the operator's display, wherever it goes: the scene drawn by the renderer, the
//! gripper close-up, and egui's panels over them, into a window's surface texture or an
//! offscreen one ([`Offscreen`], for benches and tests). The window and the offscreen frame
//! share every step.

use std::sync::Arc;

use control::records::TickRecord;
use kinematics::Robot;
use nalgebra::{Point3, Vector3};
use render::content::Item;
use render::wgpu;
use render::{CameraName, ColorTarget};

use crate::WindowError;
use crate::hud;
use crate::panels::{self, Actions, Panels};
use crate::path::PathTracker;
use crate::scene::{self, Toggles};
use render::ui::Painter;

/// The gripper close-up's size in the panel.
pub const CLOSE_UP: [u32; 2] = [320, 240];
/// In software rendering the close-up is drawn every this many frames (it costs a shadow and
/// a main pass of its own).
const SOFTWARE_CLOSE_UP_EVERY: u64 = 3;

/// The font the plots use too (egui's own are not bundled).
static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

/// egui as every window of vcr's draws it: its font, dark, and each frame complete.
pub(crate) fn egui_context() -> egui::Context {
    let egui_ctx = egui::Context::default();
    egui_ctx.set_fonts(fonts());
    egui_ctx.set_visuals(egui::Visuals::dark());
    // A panel's first pass only measures it (nothing is drawn): let egui run the second
    // pass in the same frame, so that even the first frame shows every panel.
    egui_ctx.options_mut(|o| o.max_passes = std::num::NonZeroUsize::MIN.saturating_add(1));
    egui_ctx
}

fn fonts() -> egui::FontDefinitions {
    let mut fonts = egui::FontDefinitions::empty();
    fonts.font_data.insert(
        "DejaVuSans".into(),
        Arc::new(egui::FontData::from_static(FONT)),
    );
    for family in [egui::FontFamily::Proportional, egui::FontFamily::Monospace] {
        fonts.families.insert(family, vec!["DejaVuSans".into()]);
    }
    fonts
}

struct CloseUp {
    view: wgpu::TextureView,
    id: egui::TextureId,
}

/// The renderer, egui and the close-up's target, for one output format. The scene is drawn
/// through an sRGB view of the target (its shader writes linear colour) and egui through the
/// plain one where the target allows both: egui then skips a linear-to-sRGB conversion per
/// pixel, which software rendering feels.
pub struct Station {
    pub renderer: render::Renderer,
    pub egui_ctx: egui::Context,
    painter: Painter,
    /// egui's view of the target, and the scene's (its sRGB form).
    format: wgpu::TextureFormat,
    scene_format: wgpu::TextureFormat,
    close_up: CloseUp,
    /// The scene's MSAA and how often the close-up is drawn, for this adapter.
    pub samples: u32,
    close_up_every: u64,
    frames: u64,
}

/// What one frame shows.
#[derive(Debug)]
pub struct Frame<'a> {
    pub items: &'a [Item],
    /// The close-up's: the model's own scene, also where the main view is over a picture.
    pub close_items: &'a [Item],
    pub main_view: render::camera::CameraView,
    pub close_view: render::camera::CameraView,
    pub draw_close_up: bool,
}

impl std::fmt::Debug for Station {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Station")
            .field("renderer", &self.renderer)
            .field("format", &self.format)
            .field("samples", &self.samples)
            .finish()
    }
}

impl Station {
    /// A station drawing into targets of `format` (which must allow a view in its sRGB form);
    /// `msaa_samples` 0 picks by the adapter.
    pub fn new(renderer: render::Renderer, format: wgpu::TextureFormat, msaa_samples: u32) -> Self {
        let scene_format = format.add_srgb_suffix();
        let egui_ctx = egui_context();
        let mut painter = Painter::new(renderer.device(), format);
        let texture = renderer.device().create_texture(&wgpu::TextureDescriptor {
            label: Some("gripper close-up"),
            size: wgpu::Extent3d {
                width: CLOSE_UP[0],
                height: CLOSE_UP[1],
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: scene_format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::TEXTURE_BINDING,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let id =
            painter.register_native_texture(renderer.device(), &view, egui::TextureFilter::Linear);
        let software = renderer.adapter_info().device_type == wgpu::DeviceType::Cpu;
        let samples = match (msaa_samples, software) {
            (0, true) => 1,
            (0, false) => 4,
            (n, _) => n,
        };
        Self {
            renderer,
            egui_ctx,
            painter,
            format,
            scene_format,
            close_up: CloseUp { view, id },
            samples,
            close_up_every: if software { SOFTWARE_CLOSE_UP_EVERY } else { 1 },
            frames: 0,
        }
    }

    /// Draws a frame into `texture`: the close-up in its own submission, then the scene and
    /// the panels recorded into `encoder` for the caller to submit.
    /// `ui` draws the panels, given the close-up's texture.
    pub fn draw(
        &mut self,
        encoder: &mut wgpu::CommandEncoder,
        texture: &wgpu::Texture,
        raw: egui::RawInput,
        frame: &Frame<'_>,
        mut ui: impl FnMut(&egui::Context, (egui::TextureId, egui::Vec2)),
    ) -> Result<egui::PlatformOutput, WindowError> {
        let size = [texture.width(), texture.height()];
        let view = |format| {
            texture.create_view(&wgpu::TextureViewDescriptor {
                format: Some(format),
                ..Default::default()
            })
        };
        let (target, scene_view) = (view(self.format), view(self.scene_format));
        let close_up = (
            self.close_up.id,
            egui::Vec2::new(CLOSE_UP[0] as f32, CLOSE_UP[1] as f32),
        );
        let mut out = self.egui_ctx.run_pass(raw, |ctx| ui(ctx, close_up));
        let jobs = self
            .egui_ctx
            .tessellate(std::mem::take(&mut out.shapes), out.pixels_per_point);
        let device = self.renderer.device().clone();
        let queue = self.renderer.queue().clone();
        // egui's texture changes are applied whether or not the frame is shown.
        self.painter
            .update_textures(&device, &queue, std::mem::take(&mut out.textures_delta));

        if frame.draw_close_up && self.frames.is_multiple_of(self.close_up_every) {
            // Its own submission: the renderer's uniforms are written per view drawn.
            let mut close = device.create_command_encoder(&Default::default());
            let close_target = ColorTarget {
                view: &self.close_up.view,
                format: self.scene_format,
                width: CLOSE_UP[0],
                height: CLOSE_UP[1],
            };
            self.renderer.encode(
                &mut close,
                frame.close_items,
                &frame.close_view,
                close_target,
                self.samples,
            )?;
            queue.submit([close.finish()]);
        }
        self.frames += 1;
        let scene_target = ColorTarget {
            view: &scene_view,
            format: self.scene_format,
            width: size[0],
            height: size[1],
        };
        self.renderer.encode(
            encoder,
            frame.items,
            &frame.main_view,
            scene_target,
            self.samples,
        )?;
        let prepared = self
            .painter
            .prepare(&device, &queue, &jobs, size, out.pixels_per_point);
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("hud"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: &target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Load,
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        self.painter.paint(&mut pass, &prepared);
        drop(pass);
        Ok(out.platform_output)
    }
}

/// A camera's view, following the gripper for the close-up, shifted by the operator's pan.
pub fn camera_view(
    robot: &Robot,
    name: CameraName,
    pan: Vector3<f64>,
    tick: Option<&TickRecord>,
) -> render::camera::CameraView {
    let q = tick.and_then(|t| t.virtual_q.or(t.predicted_q).or(t.real_q));
    let gripper: Point3<f64> = q.map_or(Point3::new(0.9, 0.3, 0.0), |q| {
        robot
            .frames_at(&q)
            .base_from_fixed_plate
            .translation
            .vector
            .into()
    });
    let mut v = name.view(gripper);
    v.eye += pan;
    v.target += pan;
    v
}

/// A tick's frame: its items (its predicted path taken into `path` first) and the views of
/// `camera` (shifted by `pan`) and of the close-up.
#[allow(clippy::too_many_arguments)] // each is one of the frame's inputs
pub fn build_frame<'a>(
    robot: &Robot,
    tick: Option<&TickRecord>,
    path: &mut PathTracker,
    toggles: Toggles,
    safety: &control::safety::SafetyConfig,
    camera: CameraName,
    pan: Vector3<f64>,
    site: Option<&crate::site_view::SiteShot>,
    (items, close_items): (&'a mut Vec<Item>, &'a mut Vec<Item>),
) -> Frame<'a> {
    items.clear();
    close_items.clear();
    // Over a camera's picture the delayed robot is the one the picture shows: at its capture.
    let shown = tick.map(|t| TickRecord {
        real_q: site.and_then(|s| s.real_at_capture).or(t.real_q),
        ..*t
    });
    if let Some(t) = shown.as_ref() {
        let predicted_path = t.virtual_q.map(|v| {
            path.observe(robot, t.t_us, &v);
            let uplink_us = (t.uplink_ms.unwrap_or(0.0) * 1e3) as u64;
            path.path(
                robot,
                t.t_us,
                uplink_us,
                t.predicted_q.as_ref(),
                &v,
                &t.decision.rates,
            )
        });
        scene::items(
            robot,
            t,
            predicted_path.as_ref(),
            toggles,
            safety,
            site.is_some(),
            items,
        );
        if site.is_some() {
            let path = predicted_path.as_ref();
            scene::items(robot, t, path, toggles, safety, false, close_items);
        }
    }
    let (items, close_items): (&'a Vec<Item>, &'a Vec<Item>) = (items, close_items);
    Frame {
        close_items: if site.is_some() { close_items } else { items },
        items,
        main_view: site.map_or_else(|| camera_view(robot, camera, pan, tick), |s| s.view),
        close_view: camera_view(robot, CameraName::Gripper, pan, tick),
        draw_close_up: toggles.close_up,
    }
}

/// The operator's display drawn offscreen, HUD and all, exactly as the window draws it: for
/// the benches and for tests without a display.
pub struct Offscreen {
    station: Station,
    texture: wgpu::Texture,
    robot: Robot,
    options: crate::WindowOptions,
    toggles: Toggles,
    path: PathTracker,
    items: Vec<Item>,
    close_items: Vec<Item>,
}

impl std::fmt::Debug for Offscreen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Offscreen")
            .field("size", &self.texture.size())
            .finish()
    }
}

impl Offscreen {
    /// An offscreen display of the options' size, in the BGRA format windows present.
    pub fn new(robot: Robot, options: crate::WindowOptions) -> Result<Self, WindowError> {
        let meshes = assets::Meshes::load(None).map_err(|e| WindowError::Meshes(e.to_string()))?;
        let renderer = render::Renderer::new(|n| meshes.get(n).cloned())?;
        let format = wgpu::TextureFormat::Bgra8Unorm;
        let texture = renderer.device().create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen display"),
            size: wgpu::Extent3d {
                width: options.width,
                height: options.height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            // Copied into, as a window's surface is, for the kept floor.
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::COPY_SRC
                | wgpu::TextureUsages::COPY_DST,
            view_formats: &[format.add_srgb_suffix()],
        });
        Ok(Self {
            station: Station::new(renderer, format, options.msaa_samples),
            texture,
            robot,
            options,
            toggles: Toggles::default(),
            path: PathTracker::default(),
            items: Vec::with_capacity(256),
            close_items: Vec::with_capacity(256),
        })
    }

    /// Draws one frame of `tick` with `status` in the HUD, and waits for it to finish.
    pub fn draw(&mut self, tick: &TickRecord, status: &hud::HudStatus) -> Result<(), WindowError> {
        let frame = build_frame(
            &self.robot,
            Some(tick),
            &mut self.path,
            self.toggles,
            &self.options.safety,
            self.options.camera,
            Vector3::zeros(),
            None,
            (&mut self.items, &mut self.close_items),
        );
        let raw = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(
                egui::Pos2::ZERO,
                egui::Vec2::new(self.options.width as f32, self.options.height as f32),
            )),
            ..Default::default()
        };
        let lines = hud::lines(Some(tick), status);
        let mut camera = self.options.camera;
        let mut toggles = self.toggles;
        let device = self.station.renderer.device().clone();
        let mut encoder = device.create_command_encoder(&Default::default());
        let _ = self
            .station
            .draw(&mut encoder, &self.texture, raw, &frame, |ctx, close_up| {
                let _: Actions = panels::draw(
                    ctx,
                    Panels {
                        lines: &lines,
                        estop_latched: tick.estop_latched,
                        fps: 0.0,
                        toggles: &mut toggles,
                        camera: &mut camera,
                        close_up: Some(close_up),
                        timeline: None,
                        live: true,
                        pattern: None,
                        site_cameras: &[],
                        site_camera: &mut None,
                    },
                );
            })?;
        self.station.renderer.queue().submit([encoder.finish()]);
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| WindowError::Open(e.to_string()))?;
        Ok(())
    }

    /// The last frame drawn, as RGBA.
    pub fn image(&mut self) -> Result<render::Image, WindowError> {
        Ok(self.station.renderer.read_back(&self.texture)?)
    }
}
