//! The HUD and panels drawn with egui over the scene: the status lines, the e-stop banner,
//! the E-STOP and reset buttons, cameras and what is shown, the gripper close-up, and for a
//! recording the timeline.

use crate::OverlayStyle;
use egui::{Align2, Color32, RichText, Vec2};
use render::CameraName;

use control::pattern::{PatternSwitch, StickPattern};

use crate::hud::{Line, LineLevel};
use crate::scene::Toggles;
use crate::timeline::{SPEEDS, Timeline};

/// What the operator did in the panels this frame.
#[derive(Clone, Copy, Debug, Default)]
pub struct Actions {
    pub estop: bool,
    pub reset: bool,
}

/// What the panels show and change.
pub struct Panels<'a> {
    pub lines: &'a [Line],
    pub estop_latched: bool,
    pub fps: f64,
    pub toggles: &'a mut Toggles,
    pub camera: &'a mut CameraName,
    pub close_up: Option<(egui::TextureId, Vec2)>,
    pub timeline: Option<&'a mut Timeline>,
    /// E-STOP and reset act on a live machine only.
    pub live: bool,
    /// The sticks' pattern, where the input has sticks.
    pub pattern: Option<&'a PatternSwitch>,
    /// The site cameras by name, and which one is shown (its video behind the robot).
    pub site_cameras: &'a [String],
    pub site_camera: &'a mut Option<usize>,
}

fn colour(level: LineLevel) -> Color32 {
    match level {
        LineLevel::Ok => Color32::from_rgb(225, 235, 240),
        LineLevel::Notice => Color32::from_rgb(255, 205, 90),
        LineLevel::Alarm => Color32::from_rgb(255, 95, 80),
    }
}

/// The dark, rounded backing of every panel, readable over sky and floor alike.
fn backing() -> egui::Frame {
    egui::Frame::NONE
        .fill(Color32::from_black_alpha(215))
        .inner_margin(8.0)
        .corner_radius(4.0)
}

fn hud(ctx: &egui::Context, lines: &[Line], fps: f64) {
    egui::Area::new(egui::Id::unique("hud"))
        .fade_in(false)
        .anchor(Align2::LEFT_TOP, [10.0, 10.0])
        .show(ctx, |ui| {
            backing().show(ui, |ui| {
                egui::Grid::new("hud lines").num_columns(2).show(ui, |ui| {
                    for l in lines {
                        ui.label(
                            RichText::new(l.label)
                                .color(Color32::from_gray(170))
                                .monospace(),
                        );
                        ui.label(RichText::new(&l.value).color(colour(l.level)).monospace());
                        ui.end_row();
                    }
                    ui.label(
                        RichText::new("display")
                            .color(Color32::from_gray(170))
                            .monospace(),
                    );
                    ui.label(
                        RichText::new(format!("{fps:.0} fps"))
                            .color(colour(LineLevel::Ok))
                            .monospace(),
                    );
                    ui.end_row();
                });
            });
        });
}

fn banner(ctx: &egui::Context) {
    egui::Area::new(egui::Id::unique("estop banner"))
        .fade_in(false)
        .anchor(Align2::CENTER_BOTTOM, [0.0, -70.0])
        .show(ctx, |ui| {
            egui::Frame::NONE
                .fill(Color32::from_rgb(200, 20, 20))
                .inner_margin(12.0)
                .corner_radius(6.0)
                .show(ui, |ui| {
                    ui.add(
                        egui::Label::new(
                            RichText::new("E-STOP LATCHED — release the deadman, then reset")
                                .size(22.0)
                                .strong()
                                .color(Color32::WHITE),
                        )
                        .extend(),
                    );
                });
        });
}

fn controls(ctx: &egui::Context, p: &mut Panels<'_>, actions: &mut Actions) {
    egui::Area::new(egui::Id::unique("controls"))
        .fade_in(false)
        .anchor(Align2::RIGHT_TOP, [-10.0, 10.0])
        .show(ctx, |ui| {
            backing().show(ui, |ui| {
                ui.set_max_width(p.close_up.map_or(200.0, |(_, s)| s.x));
                if p.live {
                    let estop = egui::Button::new(
                        RichText::new("E-STOP")
                            .size(30.0)
                            .strong()
                            .color(Color32::WHITE),
                    )
                    .fill(Color32::from_rgb(210, 25, 25))
                    .min_size(Vec2::new(180.0, 70.0));
                    actions.estop |= ui.add(estop).clicked();
                    actions.reset |= ui.button("Reset e-stop").clicked();
                    ui.separator();
                }
                ui.horizontal_wrapped(|ui| {
                    for (name, cam) in [
                        ("operator", CameraName::Operator),
                        ("side", CameraName::Side),
                        ("top", CameraName::Top),
                        ("gripper", CameraName::Gripper),
                    ] {
                        let chosen = *p.camera == cam && p.site_camera.is_none();
                        if ui.selectable_label(chosen, name).clicked() {
                            *p.camera = cam;
                            *p.site_camera = None;
                        }
                    }
                    for (k, name) in p.site_cameras.iter().enumerate() {
                        let label = format!("{name} (video)");
                        if ui
                            .selectable_label(*p.site_camera == Some(k), label)
                            .clicked()
                        {
                            *p.site_camera = Some(k);
                        }
                    }
                });
                if let Some(switch) = p.pattern {
                    sticks(ui, switch);
                    ui.separator();
                }
                ui.checkbox(&mut p.toggles.predicted, "predicted machine");
                ui.checkbox(&mut p.toggles.real, "delayed real machine");
                ui.checkbox(&mut p.toggles.path, "predicted path");
                ui.checkbox(&mut p.toggles.close_up, "gripper close-up");
                // Only where there is a picture to draw over.
                if !p.site_cameras.is_empty() {
                    ui.horizontal(|ui| {
                        ui.label("over video");
                        for (o, words) in [
                            (OverlayStyle::Outline, "outlines"),
                            (OverlayStyle::Shaded, "shaded"),
                            (OverlayStyle::None, "none"),
                        ] {
                            ui.radio_value(&mut p.toggles.overlay, o, words);
                        }
                    });
                }
                if let (true, Some((id, size))) = (p.toggles.close_up, p.close_up) {
                    ui.image(egui::load::SizedTexture::new(id, size));
                }
            });
        });
}

fn timeline(ctx: &egui::Context, t: &mut Timeline) {
    egui::Area::new(egui::Id::unique("timeline"))
        .fade_in(false)
        .anchor(Align2::CENTER_BOTTOM, [0.0, -10.0])
        .show(ctx, |ui| {
            backing().show(ui, |ui| {
                ui.horizontal(|ui| {
                    if ui
                        .button(if t.playing { "pause" } else { "play" })
                        .clicked()
                    {
                        t.toggle();
                    }
                    let mut s = t.position_s();
                    // Shown to a tenth of a second without rounding the value itself: a
                    // rounded value reads as a change, a seek back each frame, and at more
                    // than 20 frames a second the replay never got past its first second.
                    let slider = egui::Slider::new(&mut s, 0.0..=t.duration_s())
                        .suffix(" s")
                        .custom_formatter(|v, _| format!("{v:.1}"));
                    if ui.add_sized([420.0, 20.0], slider).changed() {
                        t.seek(s);
                    }
                    egui::ComboBox::from_id_salt("speed")
                        .selected_text(format!("{}×", t.speed))
                        .show_ui(ui, |ui| {
                            for v in SPEEDS {
                                ui.selectable_value(&mut t.speed, v, format!("{v}×"));
                            }
                        });
                });
            });
        });
}

/// Draws every panel; returns what the operator pressed.
/// The active stick pattern as a small diagram — each stick a circle with what its two axes do
/// (forward at the top, right at the side) — and the choice of pattern, which takes effect
/// once the deadman is released.
fn sticks(ui: &mut egui::Ui, switch: &PatternSwitch) {
    let active = switch.active();
    ui.horizontal(|ui| {
        ui.label(RichText::new("sticks").color(Color32::from_gray(170)));
        for p in StickPattern::ALL {
            if ui
                .selectable_label(switch.requested() == p, p.name())
                .clicked()
            {
                switch.request(p);
            }
        }
    });
    if switch.pending() {
        ui.label(
            RichText::new(format!(
                "{} on the deadman's release",
                switch.requested().name()
            ))
            .color(colour(LineLevel::Notice)),
        );
    }
    let Some(layout) = active.layout() else {
        ui.label(RichText::new("custom mapping").color(colour(LineLevel::Ok)));
        return;
    };
    let [lx, ly, rx, ry] = layout.words();
    let (rect, _) = ui.allocate_exact_size(Vec2::new(180.0, 70.0), egui::Sense::hover());
    let painter = ui.painter_at(rect);
    let text = colour(LineLevel::Ok);
    let font = egui::FontId::proportional(11.0);
    for (k, (vertical, horizontal)) in [(ly, lx), (ry, rx)].into_iter().enumerate() {
        let centre = rect.left_center() + Vec2::new(45.0 + 90.0 * k as f32, 5.0);
        painter.circle_stroke(
            centre,
            16.0,
            egui::Stroke::new(1.5, Color32::from_gray(150)),
        );
        painter.circle_filled(centre, 7.0, Color32::from_gray(200));
        painter.text(
            centre - Vec2::new(0.0, 20.0),
            Align2::CENTER_BOTTOM,
            format!("↕ {vertical}"),
            font.clone(),
            text,
        );
        painter.text(
            centre + Vec2::new(0.0, 20.0),
            Align2::CENTER_TOP,
            format!("↔ {horizontal}"),
            font.clone(),
            text,
        );
        painter.text(
            centre,
            Align2::CENTER_CENTER,
            ["L", "R"][k],
            egui::FontId::monospace(9.0),
            Color32::BLACK,
        );
    }
}

pub fn draw(ctx: &egui::Context, mut p: Panels<'_>) -> Actions {
    let mut actions = Actions::default();
    hud(ctx, p.lines, p.fps);
    if p.estop_latched {
        banner(ctx);
    }
    controls(ctx, &mut p, &mut actions);
    if let Some(t) = p.timeline.as_deref_mut() {
        timeline(ctx, t);
    }
    actions
}
