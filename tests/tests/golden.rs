//! Golden-image tests of the renderer, compared with NVIDIA FLIP (as wgpu's own tests are).
//!
//! References live in `tests/golden/`; `cargo xtask bless` regenerates them (it runs this test
//! with `VCR_BLESS=1`). On a mismatch the actual frame and a FLIP difference image are written
//! beside the reference as `NAME.actual.png` and `NAME.diff.png` (git-ignored).
//!
//! The frames are rendered on Mesa's lavapipe, the software Vulkan driver CI installs; the test
//! checks that this is the adapter in use (set `VCR_RENDER_ANY_ADAPTER=1` to compare on a GPU).

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::sync::{Mutex, OnceLock};

use kinematics::ik::{IkTarget, solve};
use kinematics::{JointAngles, Robot};
use nalgebra::{Isometry3, Vector3};
use render::{FrameSpec, Image, Renderer};

/// Mean FLIP error above which a frame counts as changed. Set by measurement: lavapipe renders
/// these scenes byte-identically run to run (mean 0.0), while the smallest real changes the
/// harness must catch — one joint moved by one degree, MSAA switched off — measured 0.0049 and
/// 0.0043 mean FLIP (`harness_catches_small_real_changes` prints them). 0.001 sits well between.
/// The references are lavapipe's on the CI machine: another machine's build of it (its CPU's
/// code generation) moved the floor grid's anti-aliased lines by 0.0010 to 0.0049 mean FLIP,
/// as much as a real change, so a new CI machine takes `cargo xtask bless` once.
const MEAN_FLIP_THRESHOLD: f32 = 0.001;

const WIDTH: u32 = 480;
const HEIGHT: u32 = 270;

fn renderer() -> &'static Mutex<(Robot, Renderer)> {
    static R: OnceLock<Mutex<(Robot, Renderer)>> = OnceLock::new();
    R.get_or_init(|| {
        let robot = Robot::builtin().unwrap();
        let parts = collision::parts::generate(robot.description());
        let renderer =
            Renderer::new(|n| parts.iter().find(|p| p.name == n).map(|p| p.mesh.clone()))
                .unwrap_or_else(|e| panic!("{e}"));
        let info = renderer.adapter_info();
        if std::env::var_os("VCR_RENDER_ANY_ADAPTER").is_none() {
            assert_eq!(
                info.device_type,
                wgpu_device_type_cpu(),
                "expected lavapipe, got {info:?}"
            );
            assert!(
                info.name.contains("llvmpipe"),
                "expected lavapipe, got {}",
                info.name
            );
        }
        Mutex::new((robot, renderer))
    })
}

fn wgpu_device_type_cpu() -> render::DeviceType {
    render::DeviceType::Cpu
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("golden")
}

fn render(spec: &FrameSpec) -> Image {
    let mut guard = renderer().lock().unwrap_or_else(|p| p.into_inner());
    let (robot, renderer) = &mut *guard;
    render::render_frame(renderer, robot, spec).unwrap()
}

/// Compares a frame with the reference `name`; on a mismatch writes the actual frame and the
/// FLIP difference beside it and says where.
fn compare(name: &str, actual: &Image) -> Result<f32, String> {
    vcr_tests::golden::compare(&golden_dir(), name, actual, MEAN_FLIP_THRESHOLD)
}

fn check(name: &str, spec: &FrameSpec) {
    let actual = render(spec);
    if let Err(e) = compare(name, &actual) {
        panic!("{e}");
    }
}

/// The home pose the references are drawn at.
fn home_machine() -> kinematics::MachineJoints {
    kinematics::MachineJoints {
        swing_rad: 0.0,
        boom_rad: 25f64.to_radians(),
        arm_rad: -100f64.to_radians(),
        wrist_pitch_rad: -20f64.to_radians(),
        opening_rad: 0.35,
    }
}

fn home() -> JointAngles {
    let robot = Robot::builtin().unwrap();
    robot.chain_angles(&home_machine())
}

fn spec(camera: &str, joints: JointAngles, opening: f64) -> FrameSpec {
    FrameSpec {
        width: WIDTH,
        height: HEIGHT,
        msaa_samples: 4,
        camera: camera.parse().unwrap(),
        joints_rad: joints,
        opening_rad: opening,
        ghost: None,
        bricks: Vec::new(),
    }
}

/// The gripper pointing down, closed on a brick (the grasp opening found by closing).
fn grasp_scene() -> FrameSpec {
    let robot = Robot::builtin().unwrap();
    let mut scene = collision::Scene::generated(&robot).unwrap();
    let target = Vector3::new(1.2, 0.035, 0.0);
    let open = 0.7;
    let probe = solve(
        &robot,
        &IkTarget {
            position_m: target,
            pitch_rad: Some(-core::f64::consts::FRAC_PI_2),
            opening_rad: Some(open),
        },
    )
    .unwrap();
    let f = robot.frames(&probe.chain_rad, open);
    let mid = 0.5 * (f.chain[4].translation.vector + f.base_from_lower_tip.translation.vector);
    let brick = Vector3::new(mid.x, 0.0, mid.z);
    scene.add_brick([brick.x, 0.0, brick.z], core::f64::consts::FRAC_PI_2);
    let mut m = probe.machine;
    while m.opening_rad > 0.0 {
        let fr = robot.frames_at(&m);
        if scene.update(&fr, m.opening_rad).grasped.is_some() {
            break;
        }
        m.opening_rad -= 0.2f64.to_radians();
    }
    let mut s = spec("orbit:35,20,2.2", robot.chain_angles(&m), m.opening_rad);
    s.bricks = vec![Isometry3::new(
        brick,
        Vector3::y() * core::f64::consts::FRAC_PI_2,
    )];
    s
}

#[test]
fn golden_home() {
    if !vcr_tests::graphics() {
        return;
    }
    check("home", &spec("operator", home(), 0.35));
}

#[test]
fn golden_reach() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let m = kinematics::MachineJoints {
        swing_rad: 0.0,
        boom_rad: 8f64.to_radians(),
        arm_rad: -52f64.to_radians(),
        wrist_pitch_rad: 10f64.to_radians(),
        opening_rad: 0.8,
    };
    check("reach", &spec("side", robot.chain_angles(&m), 0.8));
}

#[test]
fn golden_grasp() {
    if !vcr_tests::graphics() {
        return;
    }
    check("grasp", &grasp_scene());
}

#[test]
fn golden_ghost() {
    if !vcr_tests::graphics() {
        return;
    }
    let mut s = spec("operator", home(), 0.35);
    let mut ghost = home();
    ghost[0] -= 0.35;
    ghost[1] -= 0.1;
    s.ghost = Some((ghost, 0.5));
    check("ghost", &s);
}

#[test]
fn golden_gripper_closeup() {
    if !vcr_tests::graphics() {
        return;
    }
    check("gripper_closeup", &spec("gripper", home(), 0.6));
}

/// The delayed robot where the virtual one stands (at rest, the machine agrees with the model
/// to a fraction of a millimetre) leaves the robot as it is drawn alone, rather than tinting
/// whichever pixels of the two coincident surfaces round nearer; a few centimetres off, it shows.
#[test]
fn a_ghost_that_coincides_with_the_robot_leaves_it_as_drawn_alone() {
    if !vcr_tests::graphics() {
        return;
    }
    let alone = spec("side", home(), 0.35);
    let reference = render(&alone);
    let with_ghost = |offset_rad: f64| {
        let mut s = alone.clone();
        let mut ghost = home();
        for q in ghost.iter_mut() {
            *q += offset_rad;
        }
        s.ghost = Some((ghost, 0.35));
        vcr_tests::golden::flip(&reference, &render(&s)).unwrap().0
    };
    // 1e-5 rad moves the gripper a few hundredths of a millimetre: the depths of the two
    // surfaces then differ in their last bits, pixel by pixel.
    let (agreeing, off) = (with_ghost(1e-5), with_ghost(0.03));
    eprintln!("mean FLIP against the robot alone: ghost agreeing {agreeing}, 0.03 rad off {off}");
    assert!(
        agreeing <= MEAN_FLIP_THRESHOLD / 10.0,
        "a coinciding ghost tinted the robot: {agreeing}"
    );
    assert!(
        off > MEAN_FLIP_THRESHOLD,
        "a ghost 0.03 rad off went unseen: {off}"
    );
}

#[test]
fn harness_catches_small_real_changes() {
    if !vcr_tests::graphics() {
        return;
    }
    let base = spec("operator", home(), 0.35);
    let reference = render(&base);
    // Run to run, the software renderer is exact.
    let (same, _) = vcr_tests::golden::flip(&reference, &render(&base)).unwrap();
    assert!(
        same <= MEAN_FLIP_THRESHOLD / 10.0,
        "run-to-run noise {same}"
    );
    let mut moved = base.clone();
    moved.joints_rad[1] += 1f64.to_radians();
    let (m, _) = vcr_tests::golden::flip(&reference, &render(&moved)).unwrap();
    let mut aliased = base.clone();
    aliased.msaa_samples = 1;
    let (a, _) = vcr_tests::golden::flip(&reference, &render(&aliased)).unwrap();
    eprintln!("mean FLIP: noise {same}, boom +1° {m}, MSAA off {a}");
    assert!(
        m > MEAN_FLIP_THRESHOLD,
        "a 1° boom change went unnoticed: {m}"
    );
    assert!(
        a > MEAN_FLIP_THRESHOLD,
        "MSAA switched off went unnoticed: {a}"
    );
}

#[test]
fn a_changed_picture_fails_against_its_reference_and_leaves_the_evidence() {
    if !vcr_tests::graphics() {
        return;
    }
    if std::env::var_os("VCR_BLESS").is_some() {
        return;
    }
    // Against a scratch copy of the `home` reference, so a parallel run of golden_home is not
    // disturbed by the files this writes.
    let scratch = "home_harness_check";
    let scratch_png = golden_dir().join(format!("{scratch}.png"));
    std::fs::copy(golden_dir().join("home.png"), &scratch_png).unwrap();
    let mut moved = spec("operator", home(), 0.35);
    moved.joints_rad[2] += 1f64.to_radians();
    let result = compare(scratch, &render(&moved));
    let written = ["actual", "diff"].map(|k| golden_dir().join(format!("{scratch}.{k}.png")));
    let all_written = written.iter().all(|p| p.exists());
    for p in written.iter().chain([&scratch_png]) {
        let _ = std::fs::remove_file(p);
    }
    let err = result.expect_err("an arm moved by 1° must not match the reference");
    assert!(err.contains("mean FLIP"), "{err}");
    assert!(all_written, "actual and diff images were not written");
}

/// The operator's window frame drawn offscreen exactly as the window draws it (scene, close-up,
/// HUD, panels), for a fixed tick: the gripper in the guard's slow-down zone above the surface
/// (amber), a ghost of the delayed machine swung away, the e-stop latched (the banner), and
/// the safety reasons in words. Drawn with the MSAA the window picks on lavapipe (none).
#[test]
fn golden_window_frame() {
    if !vcr_tests::graphics() {
        return;
    }
    let robot = Robot::builtin().unwrap();
    let m = home_machine();
    let mut real = m;
    real.swing_rad -= 0.25;
    let mut tick = control::records::TickRecord {
        t_us: 1_000_000,
        virtual_q: Some(m),
        predicted_q: Some(m),
        real_q: Some(real),
        uplink_ms: Some(250.0),
        downlink_ms: Some(262.0),
        estop_latched: true,
        clearances: collision::Clearances::FAR,
        ..Default::default()
    };
    tick.clearances.gripper_surface_m = 0.03;
    tick.decision.reasons = control::safety::Reasons::ESTOP | control::safety::Reasons::DEADMAN;
    let status = window::hud::HudStatus {
        late_p99_us: 140.0,
        late_max_us: 900.0,
        recording: Some("recordings/vcr-20261215-080000.mcap".into()),
        prediction_error_mm: Some(3.2),
        ..Default::default()
    };
    let options = window::WindowConfig::default().options(
        "golden".into(),
        control::safety::SafetyConfig::default(),
        None,
    );
    let mut display = window::Offscreen::new(robot, options).unwrap();
    // egui lays its panels out in the first frame and draws them from the second, as in the
    // window.
    display.draw(&tick, &status).unwrap();
    display.draw(&tick, &status).unwrap();
    let actual = display.image().unwrap();
    if let Err(e) = compare("window_frame", &actual) {
        panic!("{e}");
    }
}
