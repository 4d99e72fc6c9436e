//! The registration against the simulator's truth: depth frames rendered from a site whose
//! bricks lie off the configured places, registered against the configured model; the pose
//! error noise-free and with the stereo noise at 1.5–3 m, the changes a moved, removed and
//! added brick make, and bad frames.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use depth::BrickPose;
use depth::fit::pose_error;
use depth::image::DepthImage;
use depth::message::WorldMessage;
use depth::raster::SiteModel;
use depth::register::{RegisterParams, Sighting, register, robot_mask};
use depth::sensor::DepthSensor;
use depth::world::{Change, WorldModel, WorldParams};
use kinematics::MachineJoints;
use rand::SeedableRng as _;

fn site() -> (SiteModel, MachineJoints) {
    let robot = kinematics::Robot::builtin().unwrap();
    // Swung away from the bricks: the robot hides none of them here (occlusion is the
    // daemon's runs' business).
    let q = MachineJoints {
        swing_rad: -1.2,
        ..robot.home()
    };
    (SiteModel::generated(robot), q)
}

/// One frame of the site with `bricks`, as `sensor` measures it (seeded noise).
fn frame(
    m: &SiteModel,
    sensor: &DepthSensor,
    q: &MachineJoints,
    bricks: &[BrickPose],
    seed: u64,
) -> DepthImage {
    let mut depth_m = m.depth(sensor, q, bricks);
    sensor.measure(&mut depth_m, &mut rand::rngs::StdRng::seed_from_u64(seed));
    DepthImage {
        width: sensor.intrinsics.width_px,
        height: sensor.intrinsics.height_px,
        capture_us: seed * 200_000,
        depth_m,
    }
}

fn observe(
    m: &SiteModel,
    sensor: &DepthSensor,
    q: &MachineJoints,
    world: &mut WorldModel,
    image: &DepthImage,
) -> Vec<Change> {
    let p = RegisterParams::for_model(m);
    let mask = robot_mask(
        sensor,
        &m.robot_triangles(sensor, q, &[]),
        p.robot_margin_px,
    );
    let obs = register(sensor, image, &mask, &world.known(&[]), &p).unwrap();
    world.apply(&obs)
}

/// A sensor `distance_m` from a brick at `at`, looking down at it from 40° up.
fn sensor_at(at: [f64; 3], distance_m: f64, noisy: bool) -> DepthSensor {
    let (e, s) = (40f64.to_radians(), 35f64.to_radians());
    let mut d = DepthSensor {
        eye_m: [
            at[0] + distance_m * e.cos() * s.cos(),
            distance_m * e.sin(),
            at[2] + distance_m * e.cos() * s.sin(),
        ],
        target_m: at,
        ..DepthSensor::default()
    };
    if !noisy {
        d.noise = None;
    }
    d
}

/// The worst pose error of the registered brick over `frames` frames, each fitted alone.
fn worst_error(noisy: bool, distance_m: f64, frames: u64) -> (f64, f64, f64, f64) {
    let (m, q) = site();
    let configured = [1.2, 0.0, 0.0, 0.4];
    let truth = [1.235, 0.0, -0.02, 0.4 + 4f64.to_radians()];
    let sensor = sensor_at([1.2, 0.0, 0.0], distance_m, noisy);
    let (mut worst_m, mut worst_rad) = (0.0f64, 0.0f64);
    let mut world = WorldModel::configured(&[configured], WorldParams::default());
    for seed in 1..=frames {
        let image = frame(&m, &sensor, &q, &[truth], seed);
        let p = RegisterParams::for_model(&m);
        let mask = robot_mask(
            &sensor,
            &m.robot_triangles(&sensor, &q, &[]),
            p.robot_margin_px,
        );
        let obs = register(
            &sensor,
            &image,
            &mask,
            &WorldModel::configured(&[configured], WorldParams::default()).known(&[]),
            &p,
        )
        .unwrap();
        let Sighting::Fitted { fit } = obs.known[0].1 else {
            panic!("frame {seed}: the brick is {:?}", obs.known[0].1)
        };
        let (d, turn) = pose_error(&fit.pose, &truth);
        worst_m = worst_m.max(d);
        worst_rad = worst_rad.max(turn);
        world.apply(&obs);
    }
    let (mean_m, mean_rad) = pose_error(&world.objects[0].pose, &truth);
    (
        worst_m,
        worst_rad.to_degrees(),
        mean_m,
        mean_rad.to_degrees(),
    )
}

#[test]
fn a_brick_off_its_configured_place_is_registered_within_2_mm_and_half_a_degree_noise_free() {
    for distance_m in [1.5, 2.25, 3.0] {
        let (m, deg, _, _) = worst_error(false, distance_m, 1);
        println!("noise-free at {distance_m} m: {:.2} mm, {deg:.3}°", m * 1e3);
        assert!(m <= 0.002 && deg <= 0.5, "{distance_m} m: {m} m, {deg}°");
    }
}

/// The aim is the registered pose the world model holds (the mean of its fits since the brick
/// last moved): a single frame's fit at 3 m turns by up to a degree and a half.
#[test]
fn with_stereo_noise_at_1_5_to_3_m_within_5_mm_and_1_degree() {
    for distance_m in [1.5, 2.25, 3.0] {
        // One second of frames: the model's pose is the mean of its fits.
        let (m, deg, mean_m, mean_deg) = worst_error(true, distance_m, 5);
        println!(
            "noisy at {distance_m} m: the model after 5 frames (1 s) {:.2} mm, {mean_deg:.2}°; the worst single frame {:.2} mm, {deg:.2}°",
            mean_m * 1e3,
            m * 1e3
        );
        assert!(
            mean_m <= 0.005 && mean_deg <= 1.0,
            "{distance_m} m: {mean_m} m, {mean_deg}°"
        );
    }
}

#[test]
fn a_moved_a_removed_and_an_added_brick_are_each_named_within_two_frames() {
    let (m, q) = site();
    let sensor = DepthSensor::default();
    let configured = [[1.2, 0.0, 0.0, 1.57], [0.9, 0.0, -0.6, 0.5]];
    let mut world = WorldModel::configured(&configured, WorldParams::default());
    let first = frame(&m, &sensor, &q, &configured, 1);
    assert_eq!(observe(&m, &sensor, &q, &mut world, &first), vec![]);
    // Brick 1 moves 42 mm, brick 2 goes, a third appears.
    let now = [[1.242, 0.0, 0.0, 1.57], [1.4, 0.0, -0.9, 0.2]];
    // A removal and an addition show in one frame; a move, when the next frame agrees.
    let mut changes = observe(
        &m,
        &sensor,
        &q,
        &mut world,
        &frame(&m, &sensor, &q, &now, 2),
    );
    changes.extend(observe(
        &m,
        &sensor,
        &q,
        &mut world,
        &frame(&m, &sensor, &q, &now, 3),
    ));
    let words: Vec<String> = changes.iter().map(ToString::to_string).collect();
    println!("{words:?}");
    assert!(
        words.iter().any(|w| w.starts_with("brick 1 moved 4")),
        "{words:?}"
    );
    assert!(words.contains(&"brick 2 removed".to_owned()), "{words:?}");
    assert!(words.contains(&"brick 3 added".to_owned()), "{words:?}");
    let present: Vec<u32> = world.present().map(|o| o.id).collect();
    assert_eq!(present, vec![1, 3]);
    let (d, _) = pose_error(&world.objects[2].pose, &now[1]);
    assert!(d < 0.005, "the new brick {d} m off");
    // The configured place of brick 2 is empty now: closing there is warned of.
    let told = WorldMessage::of(&world, 2, 0, &changes, Default::default());
    let warn = told
        .grasp_warning([0.9, 0.035, -0.6], m.brick_size_m())
        .unwrap();
    assert!(warn.contains("brick 2 was removed"), "{warn}");
    assert_eq!(
        told.grasp_warning([1.242, 0.035, 0.0], m.brick_size_m()),
        None
    );
    let back = depth::message::decode(&depth::message::encode(&told)).unwrap();
    assert_eq!(back.objects.len(), 3);
    let said: Vec<String> = back.changes.iter().map(ToString::to_string).collect();
    assert_eq!(said, words, "the changes in words, through the message");
}

#[test]
fn points_from_nothing_the_model_knows_are_named_not_taken_for_a_brick() {
    let (m, q) = site();
    let sensor = DepthSensor {
        noise: None,
        ..DepthSensor::default()
    };
    let mut world = WorldModel::configured(&[], WorldParams::default());
    // A wide low block (a pallet, 50 × 50 cm) where nothing is configured.
    let mut image = frame(&m, &sensor, &q, &[], 1);
    let base_from_sensor = sensor.base_from_sensor();
    for y in 0..image.height {
        for x in 0..image.width {
            let k = (y * image.width + x) as usize;
            let Some(local) = image.point(&sensor.intrinsics, x, y) else {
                continue;
            };
            let p = base_from_sensor * local;
            if (p.x - 0.6).abs() < 0.25 && (p.z + 1.0).abs() < 0.25 {
                // Lift the return to the pallet's top, 0.1 m, along the pixel's ray.
                let eye = base_from_sensor.translation.vector;
                let s = (eye.y - 0.1) / (eye.y - p.y);
                image.depth_m[k] *= s as f32;
            }
        }
    }
    let p = RegisterParams::for_model(&m);
    let mask = robot_mask(
        &sensor,
        &m.robot_triangles(&sensor, &q, &[]),
        p.robot_margin_px,
    );
    let obs = register(&sensor, &image, &mask, &world.known(&[]), &p).unwrap();
    println!("{:?}", obs);
    let changes = world.apply(&obs);
    assert_eq!(changes, vec![]);
    assert_eq!(world.unexplained.len(), 1, "{:?}", world.unexplained);
    assert!(world.unexplained[0].points > 500);
}

#[test]
fn an_empty_or_all_nan_frame_is_refused_and_changes_nothing() {
    let (m, _) = site();
    let sensor = DepthSensor::default();
    let mut world = WorldModel::configured(&[[1.2, 0.0, 0.0, 1.57]], WorldParams::default());
    let before = world.clone();
    let p = RegisterParams::for_model(&m);
    let n = (sensor.intrinsics.width_px * sensor.intrinsics.height_px) as usize;
    let mask = vec![f32::NAN; n];
    let nan = DepthImage {
        width: 320,
        height: 240,
        capture_us: 5,
        depth_m: vec![f32::NAN; n],
    };
    let e = register(&sensor, &nan, &mask, &world.known(&[]), &p).unwrap_err();
    assert_eq!(e.to_string(), "the depth frame holds no valid distance");
    let short = DepthImage {
        depth_m: vec![1.0; 10],
        ..nan
    };
    assert!(register(&sensor, &short, &mask, &world.known(&[]), &p).is_err());
    assert_eq!(world, before);
    let _ = &mut world;
}
