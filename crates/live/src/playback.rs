//! A recording shown again: its predictive display rendered to PNG frames, or the whole
//! recording served to the Foxglove app, paced as recorded.

use std::collections::BTreeMap;
use std::path::Path;

use crate::LiveError;
use control::records::{MAX_RECORDED_BRICKS, TickRecord};
use foxglove::messages::SceneUpdate;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use record::replay::{Recording, at};
use record::{JointStatesTopic, topics};

/// How `render_frames` draws the recording.
#[derive(Clone, Copy, Debug)]
pub struct FrameOptions {
    /// Frames per second of recording time.
    pub fps: f64,
    pub width: u32,
    pub height: u32,
    pub camera: render::CameraName,
}

/// Brick frames at `t`, from the world scene (cube centres back to bottom-face frames).
fn bricks_at(scenes: &[(u64, SceneUpdate)], t: u64, brick_height_m: f64) -> Vec<Isometry3<f64>> {
    let Some(scene) = at(scenes, t) else {
        return Vec::new();
    };
    let Some(world) = scene.entities.iter().find(|e| e.id == "world") else {
        return Vec::new();
    };
    // The last cube is the work surface.
    let n = world.cubes.len().saturating_sub(1);
    world.cubes[..n]
        .iter()
        .filter_map(|c| {
            let p = c.pose.as_ref()?;
            let (v, q) = (p.position.as_ref()?, p.orientation.as_ref()?);
            let pose = Isometry3::from_parts(
                Translation3::new(v.x, v.y, v.z),
                UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
            );
            Some(pose * Isometry3::translation(0.0, -0.5 * brick_height_m, 0.0))
        })
        .collect()
}

/// Renders the predictive display every `1 / fps` s of the recording; returns the frame count.
pub fn render_frames(rec: &Recording, o: &FrameOptions, dir: &Path) -> Result<usize, LiveError> {
    if !(o.fps.is_finite() && o.fps > 0.0 && o.fps <= 120.0) {
        return Err(LiveError::Invalid(format!(
            "--fps {} must be within (0, 120]",
            o.fps
        )));
    }
    // The same states the window plays: the predicted machine solid, the real one a ghost.
    let (robot, ticks) = ticks(rec)?;
    std::fs::create_dir_all(dir).map_err(LiveError::io(format!("creating {}", dir.display())))?;
    let meshes = assets::Meshes::load(None)?;
    let mut renderer = render::Renderer::new(|n| meshes.get(n).cloned())?;
    let step_us = (1e6 / o.fps) as u64;
    let end_us = ticks.last().map_or(0, |t| t.t_us);
    let mut frames = 0;
    let mut t_us = 0;
    while t_us <= end_us {
        let k = ticks.partition_point(|t| t.t_us <= t_us);
        let tick = &ticks[k.saturating_sub(1)];
        if let Some(q) = &tick.predicted_q {
            let spec = render::FrameSpec {
                width: o.width,
                height: o.height,
                msaa_samples: 4,
                camera: o.camera,
                joints_rad: robot.chain_angles(q),
                opening_rad: q.opening_rad,
                ghost: tick.real_q.map(|g| (robot.chain_angles(&g), g.opening_rad)),
                bricks: tick.bricks[..usize::from(tick.brick_count)].to_vec(),
            };
            let image = render::render_frame(&mut renderer, &robot, &spec)?;
            let path = dir.join(format!("frame_{frames:05}.png"));
            std::fs::write(&path, image.to_png()?)
                .map_err(LiveError::io(format!("writing {}", path.display())))?;
            frames += 1;
        }
        t_us += step_us;
    }
    Ok(frames)
}

/// The recording as the control loop's ticks, for the operator's window to play and for
/// `render_frames`: the virtual,
/// predicted and real machines and the bricks at each recorded predicted state, on the
/// recording's clock (µs from its start). What the recording does not hold (clearances, the
/// safety state of each tick) is left clear.
pub fn ticks(rec: &Recording) -> Result<(kinematics::Robot, Vec<TickRecord>), LiveError> {
    let robot = rec.robot()?;
    let virtual_q = rec.joints(JointStatesTopic::Virtual);
    let predicted = rec.joints(JointStatesTopic::Predicted);
    let real = rec.joints(JointStatesTopic::Real);
    let scenes = rec.protobuf::<SceneUpdate>(topics::SCENE_WORLD);
    let brick_h = robot.description().parts.brick_size_m[1];
    let t0 = predicted.first().map_or(0, |(t, _)| *t);
    let ticks = predicted
        .iter()
        .map(|(t, q)| {
            let bricks = bricks_at(&scenes, *t, brick_h);
            let mut tick = TickRecord {
                t_us: (t - t0) / 1000,
                virtual_q: at(&virtual_q, *t).copied().or(Some(*q)),
                predicted_q: Some(*q),
                real_q: at(&real, *t).copied(),
                clearances: collision::Clearances::FAR,
                brick_count: bricks.len().min(MAX_RECORDED_BRICKS) as u8,
                ..TickRecord::default()
            };
            for (slot, b) in tick.bricks.iter_mut().zip(&bricks) {
                *slot = *b;
            }
            tick
        })
        .collect::<Vec<_>>();
    if ticks.is_empty() {
        return Err(LiveError::Invalid(
            "the recording holds no predicted robot state to show".into(),
        ));
    }
    Ok((robot, ticks))
}

/// Serves the recording on the live server, paced as recorded, once a client has connected.
pub fn serve_live(rec: &Recording, port: u16, speed: f64) -> Result<usize, LiveError> {
    if !(speed.is_finite() && speed > 0.0 && speed <= 100.0) {
        return Err(LiveError::Invalid(format!(
            "--speed {speed} must be within (0, 100]"
        )));
    }
    let config = crate::LiveConfig {
        port,
        ..crate::LiveConfig::default()
    };
    let live = crate::LiveServer::start(&config, None)?;
    let mut channels = BTreeMap::new();
    for (id, c) in &rec.channels {
        let schema = (!c.schema_name.is_empty()).then(|| {
            foxglove::Schema::new(
                c.schema_name.clone(),
                c.schema_encoding.clone(),
                c.schema.clone(),
            )
        });
        let raw = live
            .context()
            .channel_builder(c.topic.clone())
            .message_encoding(c.message_encoding.clone())
            .schema(schema)
            .build_raw()
            .map_err(|e| LiveError::Channel {
                topic: c.topic.clone(),
                why: e.to_string(),
            })?;
        channels.insert(*id, raw);
    }
    {
        use std::io::Write as _;
        let _ = writeln!(
            std::io::stderr().lock(),
            "live view: ws://127.0.0.1:{} (waiting for a client)",
            live.port()
        );
    }
    while live.client_count() == 0 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // A moment for the client to subscribe to what was advertised.
    std::thread::sleep(std::time::Duration::from_millis(500));
    let start = std::time::Instant::now();
    let t0 = rec.time_range_ns().map_or(0, |(t, _)| t);
    let mut sent = 0;
    for m in &rec.messages {
        let due = std::time::Duration::from_secs_f64((m.log_time_ns - t0) as f64 * 1e-9 / speed);
        if let Some(wait) = due.checked_sub(start.elapsed()) {
            std::thread::sleep(wait);
        }
        if let Some(c) = channels.get(&m.channel) {
            c.log_with_meta(
                &m.data,
                foxglove::PartialMetadata {
                    log_time: Some(m.log_time_ns),
                },
            );
            sent += 1;
        }
    }
    live.stop();
    Ok(sent)
}
