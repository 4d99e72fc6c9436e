//! What the overlays leave of the camera's picture: the machine as a site camera shows it is
//! the picture, the window draws the virtual and the predicted robot over it where they agree
//! with it (a machine at rest), and the share of the machine's pixels the overlays leave as
//! they were — and the mean FLIP of the machine's region against the picture alone — is
//! judged with outlines, beside the translucent solids drawn before them.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use control::records::TickRecord;
use kinematics::{MachineJoints, Robot};
use render::camera::CameraName;
use render::{Image, Renderer};
use window::scene::{Toggles, items};

const SIZE: [u32; 2] = [1280, 720];

/// A pixel the overlays left as the picture had it (8-bit channels; the overlays' colours
/// differ from the machine's by far more).
const UNCHANGED: i32 = 12;

fn differs(a: &[u8], b: &[u8], by: i32) -> bool {
    a.iter()
        .zip(b)
        .take(3)
        .any(|(x, y)| (i32::from(*x) - i32::from(*y)).abs() > by)
}

struct Measure {
    /// Share of the machine's pixels left unchanged.
    readable: f64,
    /// Mean FLIP over the machine's pixels, against the picture alone.
    flip: f64,
}

/// The picture of the machine at `q`, the overlays drawn over it as `toggles` say, and what
/// they left of the machine's pixels.
fn measure(renderer: &mut Renderer, robot: &Robot, q: &MachineJoints, toggles: Toggles) -> Measure {
    let plate = robot.frames_at(q).base_from_fixed_plate.translation.vector;
    let mut view = CameraName::Operator.view(plate.into());
    let mut world = Vec::new();
    render::content::world_items(&[], &mut world);
    let mut machine = world.clone();
    render::content::robot_items(
        robot,
        &robot.chain_angles(q),
        q.opening_rad,
        false,
        &mut machine,
    );
    let [w, h] = SIZE;
    let site = renderer.render(&world, &view, w, h, 1).unwrap();
    let picture = renderer.render(&machine, &view, w, h, 1).unwrap();
    let mask: Vec<bool> = site
        .rgba
        .chunks_exact(4)
        .zip(picture.rgba.chunks_exact(4))
        .map(|(a, b)| differs(a, b, 3))
        .collect();
    renderer
        .set_backdrop(&picture.rgb(), picture.width, picture.height)
        .unwrap();
    view.backdrop = true;
    view.aspect = Some(f64::from(w) / f64::from(h));
    let tick = TickRecord {
        virtual_q: Some(*q),
        predicted_q: Some(*q),
        real_q: Some(*q),
        // Clear of everything: no guard's colours.
        clearances: collision::Clearances::FAR,
        ..TickRecord::default()
    };
    let mut overlays = Vec::new();
    let safety = control::safety::SafetyConfig::default();
    items(robot, &tick, None, toggles, &safety, true, &mut overlays);
    let shown: Image = renderer.render(&overlays, &view, w, h, 1).unwrap();
    renderer.clear_backdrop();
    let flip = vcr_tests::golden::flip_per_pixel(&picture, &shown).unwrap();
    let machine_px = mask.iter().filter(|m| **m).count();
    assert!(machine_px > 20_000, "the machine fills {machine_px} px");
    let (mut kept, mut flip_sum) = (0usize, 0.0f64);
    let pixels = picture.rgba.chunks_exact(4).zip(shown.rgba.chunks_exact(4));
    for (k, (p, s)) in pixels.enumerate().filter(|(k, _)| mask[*k]) {
        kept += usize::from(!differs(p, s, UNCHANGED));
        flip_sum += f64::from(flip[k]);
    }
    if let Some(dir) = std::env::var_os("VCR_OVERLAY_SHOTS") {
        let name = format!("{:?}", toggles.overlay).to_lowercase();
        let path = std::path::Path::new(&dir).join(format!("overlay_{name}.png"));
        std::fs::write(path, shown.to_png().unwrap()).unwrap();
    }
    Measure {
        readable: kept as f64 / machine_px as f64,
        flip: flip_sum / machine_px as f64,
    }
}

#[test]
fn outlines_leave_the_videos_machine_readable_where_shaded_overlays_covered_it() {
    if !vcr_tests::graphics() {
        return;
    }
    let meshes = assets::Meshes::load(None).unwrap();
    let mut renderer = Renderer::new(|n| meshes.get(n).cloned()).unwrap();
    let robot = Robot::builtin().unwrap();
    let q = MachineJoints {
        boom_rad: 0.3,
        arm_rad: -0.9,
        wrist_pitch_rad: -0.6,
        opening_rad: 0.4,
        ..MachineJoints::default()
    };
    let outline = measure(&mut renderer, &robot, &q, Toggles::default());
    let shaded = measure(
        &mut renderer,
        &robot,
        &q,
        Toggles {
            overlay: window::OverlayStyle::Shaded,
            ..Toggles::default()
        },
    );
    println!(
        "the machine's pixels left readable: outlines {:.1} % (mean FLIP {:.3}), shaded {:.1} % (mean FLIP {:.3})",
        100.0 * outline.readable,
        outline.flip,
        100.0 * shaded.readable,
        shaded.flip
    );
    assert!(outline.readable >= 0.8, "outlines cover the machine");
    assert!(shaded.readable < 0.2, "the shaded overlays were measured");
    assert!(
        outline.flip < shaded.flip,
        "outlines changed the machine's look more"
    );
}
