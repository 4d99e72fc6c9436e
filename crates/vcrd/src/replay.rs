//! `vcrd replay FILE`: what a recording holds (duration, channels, counts, link statistics,
//! the prediction error against the simulator's ground truth), its predictive display rendered
//! to PNG frames (`--render DIR`), or the recording served to the Foxglove app as if the
//! machine were running (`--live`). A recording cut short by a crash is read up to where it
//! ends, and said to be so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use clap::Args;
use foxglove::messages::{JointStates, SceneUpdate};
use kinematics::{MachineJoints, Robot};
use mcap::records::Record as McapRecord;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::record::{JointStatesTopic, joints_from_states, topics};
use crate::stats::{percentiles, rms};

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The MCAP recording.
    pub file: PathBuf,
    /// Render the predictive display (predicted robot solid, real robot ghost) to PNG frames
    /// in this folder.
    #[arg(long, value_name = "DIR")]
    pub render: Option<PathBuf>,
    /// Frames per second of recording time, with --render.
    #[arg(long, default_value_t = 5.0)]
    pub fps: f64,
    #[arg(long, default_value_t = 640)]
    pub width: u32,
    #[arg(long, default_value_t = 360)]
    pub height: u32,
    /// Camera, with --render: operator, side, top, gripper or orbit:YAW,PITCH[,DIST].
    #[arg(long, default_value = "operator")]
    pub camera: render::CameraName,
    /// Serve the recording to the Foxglove app, paced as recorded, once a client connects.
    #[arg(long)]
    pub live: bool,
    /// Live view port (0: any free port).
    #[arg(long, default_value_t = 8765)]
    pub live_port: u16,
    /// Playback speed, with --live.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Print a JSON topic's messages instead, one per line with its time (s from the start).
    #[arg(long, value_name = "TOPIC")]
    pub topic: Option<String>,
}

/// A channel of the recording.
#[derive(Clone, Debug)]
pub struct ChannelInfo {
    pub topic: String,
    pub schema_name: String,
    pub schema_encoding: String,
    pub schema: Vec<u8>,
    pub message_encoding: String,
    pub messages: u64,
}

/// One recorded message.
#[derive(Clone, Debug)]
pub struct RecordedMessage {
    pub channel: u16,
    pub log_time_ns: u64,
    pub data: Vec<u8>,
}

/// A whole recording in memory.
#[derive(Debug, Default)]
pub struct Recording {
    pub channels: BTreeMap<u16, ChannelInfo>,
    pub messages: Vec<RecordedMessage>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub attachments: Vec<(String, Vec<u8>)>,
    /// The file was closed properly (its summary and footer are there).
    pub complete: bool,
    /// Why reading stopped early, when it did.
    pub truncated: Option<String>,
}

impl Recording {
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_bytes(&bytes).with_context(|| format!("reading {}", path.display()))
    }

    pub fn from_bytes(bytes: &[u8]) -> anyhow::Result<Self> {
        if !bytes.starts_with(mcap::MAGIC) {
            anyhow::bail!("not an MCAP file (no MCAP magic at the start)");
        }
        let mut out = Self::default();
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        let records = mcap::read::ChunkFlattener::new(bytes)
            .map_err(|e| anyhow::anyhow!("not an MCAP file: {e}"))?;
        for r in records {
            let r = match r {
                Ok(r) => r,
                Err(e) => {
                    out.truncated = Some(e.to_string());
                    break;
                }
            };
            match r {
                McapRecord::Schema { header, data } => {
                    schemas.insert(header.id, (header.name, header.encoding, data.into_owned()));
                }
                McapRecord::Channel(c) => {
                    let (name, enc, data) = schemas.get(&c.schema_id).cloned().unwrap_or_default();
                    out.channels.entry(c.id).or_insert(ChannelInfo {
                        topic: c.topic,
                        schema_name: name,
                        schema_encoding: enc,
                        schema: data,
                        message_encoding: c.message_encoding,
                        messages: 0,
                    });
                }
                McapRecord::Message { header, data } => {
                    if let Some(c) = out.channels.get_mut(&header.channel_id) {
                        c.messages += 1;
                    }
                    out.messages.push(RecordedMessage {
                        channel: header.channel_id,
                        log_time_ns: header.log_time,
                        data: data.into_owned(),
                    });
                }
                McapRecord::Metadata(m) => {
                    out.metadata.insert(m.name, m.metadata);
                }
                McapRecord::Attachment { header, data, .. } => {
                    out.attachments.push((header.name, data.into_owned()));
                }
                McapRecord::DataEnd(_) | McapRecord::Footer(_) => out.complete = true,
                _ => {}
            }
        }
        // Chunks are written in time order, but sort anyway: readers may rely on it.
        out.messages.sort_by_key(|m| m.log_time_ns);
        Ok(out)
    }

    fn channel_ids(&self, topic: &str) -> Vec<u16> {
        self.channels
            .iter()
            .filter(|(_, c)| c.topic == topic)
            .map(|(id, _)| *id)
            .collect()
    }

    pub fn on_topic<'a>(&'a self, topic: &str) -> impl Iterator<Item = &'a RecordedMessage> {
        let ids = self.channel_ids(topic);
        self.messages
            .iter()
            .filter(move |m| ids.contains(&m.channel))
    }

    /// A JSON topic's messages, decoded (those that do not decode are skipped).
    pub fn json<T: DeserializeOwned>(&self, topic: &str) -> Vec<(u64, T)> {
        self.on_topic(topic)
            .filter_map(|m| Some((m.log_time_ns, serde_json::from_slice(&m.data).ok()?)))
            .collect()
    }

    /// A protobuf topic's messages, decoded.
    pub fn protobuf<T: foxglove::Decode>(&self, topic: &str) -> Vec<(u64, T)> {
        self.on_topic(topic)
            .filter_map(|m| Some((m.log_time_ns, T::decode(&m.data[..]).ok()?)))
            .collect()
    }

    /// One robot's joints over time.
    pub fn joints(&self, which: JointStatesTopic) -> Vec<(u64, MachineJoints)> {
        self.protobuf::<JointStates>(which.topic())
            .into_iter()
            .filter_map(|(t, m)| Some((t, joints_from_states(&m)?)))
            .collect()
    }

    /// The robot the recording was made with (its description is stored in the metadata).
    pub fn robot(&self) -> anyhow::Result<Robot> {
        match self.metadata.get("vcr").and_then(|m| m.get("robot_toml")) {
            Some(text) => Robot::from_toml_str(text).context("the recording's robot description"),
            None => Robot::builtin().context("loading the built-in robot"),
        }
    }

    pub fn time_range_ns(&self) -> Option<(u64, u64)> {
        Some((
            self.messages.first()?.log_time_ns,
            self.messages.last()?.log_time_ns,
        ))
    }
}

/// The value of a time series at `t` (the latest sample at or before it).
pub fn at<T>(series: &[(u64, T)], t: u64) -> Option<&T> {
    let i = series.partition_point(|(s, _)| *s <= t);
    series.get(i.checked_sub(1)?).map(|(_, v)| v)
}

/// The sample nearest `t`, within `tolerance_ns`.
pub fn nearest<T>(series: &[(u64, T)], t: u64, tolerance_ns: u64) -> Option<&T> {
    let i = series.partition_point(|(s, _)| *s < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|k| series.get(k))
        .filter(|(s, _)| s.abs_diff(t) <= tolerance_ns)
        .min_by_key(|(s, _)| s.abs_diff(t))
        .map(|(_, v)| v)
}

#[derive(Debug, Serialize)]
pub struct ErrorStats {
    pub samples: usize,
    pub rms_mm: f64,
    pub p99_mm: f64,
    pub max_mm: f64,
}

/// Fingertip distance (mm) of one robot against the ground truth, sample by sample.
pub fn tip_error(
    robot: &Robot,
    estimate: &[(u64, MachineJoints)],
    truth: &[(u64, MachineJoints)],
) -> Option<ErrorStats> {
    let tip = |q: &MachineJoints| robot.base_from_upper_tip(q).translation.vector;
    let mut e: Vec<f64> = truth
        .iter()
        .filter_map(|(t, q)| {
            let est = nearest(estimate, *t, 20_000_000)?;
            Some((tip(est) - tip(q)).norm() * 1e3)
        })
        .filter(|e| e.is_finite())
        .collect();
    if e.is_empty() {
        return None;
    }
    e.sort_by(f64::total_cmp);
    let (_, p99, max) = percentiles(&e);
    Some(ErrorStats {
        samples: e.len(),
        rms_mm: rms(&e),
        p99_mm: p99,
        max_mm: max,
    })
}

#[derive(Debug, Serialize)]
pub struct ChannelSummary {
    pub topic: String,
    pub schema: String,
    pub encoding: String,
    pub messages: u64,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub file: PathBuf,
    pub complete: bool,
    pub truncated: Option<String>,
    pub duration_s: f64,
    pub messages: usize,
    pub channels: Vec<ChannelSummary>,
    pub link: Option<serde_json::Value>,
    pub recorder_dropped: Option<u64>,
    pub grasp_events: usize,
    pub safety_events: usize,
    /// The predicted machine against the simulator's truth (present when simulated).
    pub prediction_error: Option<ErrorStats>,
    /// The delayed telemetry against the same truth, for comparison.
    pub delayed_error: Option<ErrorStats>,
}

pub fn summarize(path: &Path, rec: &Recording) -> anyhow::Result<Summary> {
    let robot = rec.robot()?;
    let truth = rec.joints(JointStatesTopic::Truth);
    let (t0, t1) = rec.time_range_ns().unwrap_or((0, 0));
    let dropped: Vec<(u64, crate::record::RecorderMsg)> = rec.json(topics::RECORDER);
    Ok(Summary {
        file: path.to_owned(),
        complete: rec.complete,
        truncated: rec.truncated.clone(),
        duration_s: (t1 - t0) as f64 * 1e-9,
        messages: rec.messages.len(),
        channels: rec
            .channels
            .values()
            .map(|c| ChannelSummary {
                topic: c.topic.clone(),
                schema: c.schema_name.clone(),
                encoding: c.message_encoding.clone(),
                messages: c.messages,
            })
            .collect(),
        link: rec
            .json::<serde_json::Value>(topics::LINK_STATS)
            .pop()
            .map(|(_, v)| v),
        recorder_dropped: dropped.last().map(|(_, m)| m.dropped),
        grasp_events: rec.on_topic(topics::GRASP).count(),
        safety_events: rec
            .json::<crate::record::SafetyMsg>(topics::SAFETY)
            .iter()
            .filter(|(_, m)| m.requested_rates.is_none())
            .count(),
        prediction_error: tip_error(&robot, &rec.joints(JointStatesTopic::Predicted), &truth),
        delayed_error: tip_error(&robot, &rec.joints(JointStatesTopic::Real), &truth),
    })
}

fn text(s: &Summary) -> String {
    use std::fmt::Write as _;
    let mut o = String::new();
    let _ = writeln!(o, "{}", s.file.display());
    let state = match (&s.truncated, s.complete) {
        (Some(why), _) => format!("cut short ({why}); read up to there"),
        (None, true) => "complete".into(),
        (None, false) => "not closed; read to its end".into(),
    };
    let _ = writeln!(
        o,
        "  {state}, {:.1} s, {} messages",
        s.duration_s, s.messages
    );
    let _ = writeln!(o, "  channels:");
    for c in &s.channels {
        let _ = writeln!(
            o,
            "    {:<34} {:>8}  {} ({})",
            c.topic, c.messages, c.schema, c.encoding
        );
    }
    let _ = writeln!(
        o,
        "  grasp events {}, safety changes {}, records dropped {}",
        s.grasp_events,
        s.safety_events,
        s.recorder_dropped.map_or("?".into(), |d| d.to_string())
    );
    if let Some(l) = &s.link {
        let _ = writeln!(
            o,
            "  link: sent {}, received {}, pending dropped {}",
            l["sent"], l["received"], l["pending_dropped"]
        );
        if let Some(f) = l.get("framing").filter(|f| !f.is_null()) {
            let _ = writeln!(o, "  framing: {f}");
        }
    }
    for (name, e) in [
        ("prediction error", &s.prediction_error),
        ("delayed telemetry error", &s.delayed_error),
    ] {
        match e {
            Some(e) => {
                let _ = writeln!(
                    o,
                    "  {name} (fingertip vs ground truth): RMS {:.1} mm, p99 {:.1} mm, max {:.1} mm over {} samples",
                    e.rms_mm, e.p99_mm, e.max_mm, e.samples
                );
            }
            None => {
                let _ = writeln!(o, "  {name}: no ground truth in this recording");
            }
        }
    }
    o.trim_end().to_owned()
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
pub fn render_frames(rec: &Recording, a: &ReplayArgs, dir: &Path) -> anyhow::Result<usize> {
    if !(a.fps.is_finite() && a.fps > 0.0 && a.fps <= 120.0) {
        anyhow::bail!("--fps {} must be within (0, 120]", a.fps);
    }
    let robot = rec.robot()?;
    let predicted = rec.joints(JointStatesTopic::Predicted);
    let real = rec.joints(JointStatesTopic::Real);
    let scenes = rec.protobuf::<SceneUpdate>(topics::SCENE_WORLD);
    let brick_h = robot.description().parts.brick_size_m[1];
    let (Some((t0, _)), Some((t1, _))) = (predicted.first(), predicted.last()) else {
        anyhow::bail!("the recording holds no predicted robot state to render");
    };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let meshes = crate::assets::Meshes::load(None)?;
    let mut renderer = render::Renderer::new(|n| meshes.get(n).cloned())?;
    let step_ns = (1e9 / a.fps) as u64;
    let mut frames = 0;
    let mut t = *t0;
    while t <= *t1 {
        if let Some(q) = at(&predicted, t) {
            let spec = render::FrameSpec {
                width: a.width,
                height: a.height,
                msaa_samples: 4,
                camera: a.camera,
                joints_rad: robot.chain_angles(q),
                opening_rad: q.opening_rad,
                ghost: at(&real, t).map(|g| (robot.chain_angles(g), g.opening_rad)),
                bricks: bricks_at(&scenes, t, brick_h),
            };
            let image = render::render_frame(&mut renderer, &robot, &spec)?;
            let path = dir.join(format!("frame_{frames:05}.png"));
            std::fs::write(&path, image.to_png()?)
                .with_context(|| format!("writing {}", path.display()))?;
            frames += 1;
        }
        t += step_ns;
    }
    Ok(frames)
}

/// Serves the recording on the live server, paced as recorded, once a client has connected.
pub fn serve_live(rec: &Recording, port: u16, speed: f64) -> anyhow::Result<usize> {
    if !(speed.is_finite() && speed > 0.0 && speed <= 100.0) {
        anyhow::bail!("--speed {speed} must be within (0, 100]");
    }
    let config = crate::live::LiveConfig {
        port,
        ..crate::live::LiveConfig::default()
    };
    let live = crate::live::LiveServer::start(&config, None)?;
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
            .map_err(|e| anyhow::anyhow!("channel {}: {e}", c.topic))?;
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

pub fn run(a: &ReplayArgs) -> anyhow::Result<String> {
    let rec = Recording::read(&a.file)?;
    if let Some(topic) = &a.topic {
        let t0 = rec.time_range_ns().map_or(0, |(t, _)| t);
        let lines: Vec<String> = rec
            .json::<serde_json::Value>(topic)
            .into_iter()
            .map(|(t, v)| format!("{:.3} {v}", (t - t0) as f64 * 1e-9))
            .collect();
        if lines.is_empty() {
            anyhow::bail!("no JSON messages on {topic}");
        }
        return Ok(lines.join("\n"));
    }
    let summary = summarize(&a.file, &rec)?;
    let mut out = if a.json {
        serde_json::to_string_pretty(&summary)?
    } else {
        text(&summary)
    };
    if let Some(dir) = &a.render {
        let n = render_frames(&rec, a, dir)?;
        out.push_str(&format!("\nrendered {n} frames to {}", dir.display()));
    }
    if a.live {
        let n = serve_live(&rec, a.live_port, a.speed)?;
        out.push_str(&format!("\nserved {n} messages"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_lookups() {
        let s = [(10u64, 'a'), (20, 'b'), (30, 'c')];
        assert_eq!(at(&s, 5), None);
        assert_eq!(at(&s, 10), Some(&'a'));
        assert_eq!(at(&s, 29), Some(&'b'));
        assert_eq!(nearest(&s, 26, 5), Some(&'c'));
        assert_eq!(nearest(&s, 24, 5), Some(&'b'));
        assert_eq!(nearest(&s, 45, 5), None);
    }

    #[test]
    fn garbage_is_not_a_recording() {
        assert!(Recording::from_bytes(b"definitely not mcap").is_err());
    }
}
