//! `vcrd replay FILE`: what a recording holds (duration, channels, counts, link statistics,
//! the prediction error against the simulator's ground truth), its predictive display rendered
//! to PNG frames (`--render DIR`), or the recording served to the Foxglove app as if the
//! machine were running (`--live`). A recording cut short by a crash is read up to where it
//! ends, and said to be so.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use foxglove::messages::JointStates;
use kinematics::{MachineJoints, Robot};
use mcap::records::Record as McapRecord;
use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::{JointStatesTopic, joints_from_states, topics};
use control::stats::{percentiles, rms};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("reading {path}: not an MCAP file ({why})")]
    NotMcap { path: String, why: String },
    #[error("the recording's robot description: {0}")]
    Robot(#[source] kinematics::DescriptionError),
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

/// No record or chunk of a recording is longer than this, compressed or not: a length field
/// beyond it is a corrupt file, read up to there (found by fuzzing: the MCAP crate's chunk
/// flattener trusted a chunk's stated size and tried to allocate 7 EB).
const MAX_RECORD_BYTES: usize = 256 << 20;

/// Every record of an MCAP file with its chunks unpacked, as `mcap::read::ChunkFlattener`
/// reads them, but with [`MAX_RECORD_BYTES`] as the limit on every length.
struct Records<'a> {
    buf: &'a [u8],
    reader: mcap::sans_io::LinearReader,
}

impl<'a> Records<'a> {
    fn new(buf: &'a [u8]) -> Self {
        Self {
            buf,
            reader: mcap::sans_io::LinearReader::new_with_options(
                mcap::sans_io::LinearReaderOptions::default()
                    .with_record_length_limit(MAX_RECORD_BYTES),
            ),
        }
    }
}

impl Iterator for Records<'_> {
    type Item = mcap::McapResult<McapRecord<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(mcap::sans_io::LinearReadEvent::ReadRequest(need)) => {
                    let n = need.min(self.buf.len());
                    self.reader.insert(n).copy_from_slice(&self.buf[..n]);
                    self.reader.notify_read(n);
                    self.buf = &self.buf[n..];
                }
                Ok(mcap::sans_io::LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(McapRecord::into_owned));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}

/// A site camera as a recording holds it: its name, its calibration and frame as recorded
/// with its first key frame, and its pictures (log time ns, Annex B).
#[derive(Clone, Debug)]
pub struct RecordedCamera {
    pub name: String,
    pub info: control::records::CameraInfo,
    pub pictures: Vec<(u64, Vec<u8>)>,
}

impl Recording {
    /// Every site camera with a calibration and a frame in `/tf`, by name.
    pub fn cameras(&self) -> Vec<RecordedCamera> {
        use foxglove::messages::{CameraCalibration, CompressedVideo, FrameTransforms};
        let names: std::collections::BTreeSet<String> = self
            .channels
            .values()
            .filter_map(|c| c.topic.strip_prefix("/camera/")?.strip_suffix("/video"))
            .map(str::to_owned)
            .collect();
        let tf = self.protobuf::<FrameTransforms>(topics::TF);
        names
            .into_iter()
            .filter_map(|name| {
                let (_, c) = self
                    .protobuf::<CameraCalibration>(&topics::camera_calibration(&name))
                    .into_iter()
                    .next()?;
                let frame = topics::camera_frame(&name);
                let t = tf
                    .iter()
                    .flat_map(|(_, m)| &m.transforms)
                    .find(|t| t.child_frame_id == frame)?;
                let (p, r) = (t.translation?, t.rotation?);
                let info = control::records::CameraInfo {
                    width: c.width,
                    height: c.height,
                    k: c.k.get(..9)?.try_into().ok()?,
                    parent_frame: t.parent_frame_id.clone(),
                    parent_from_camera: nalgebra::Isometry3::from_parts(
                        nalgebra::Translation3::new(p.x, p.y, p.z),
                        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                            r.w, r.x, r.y, r.z,
                        )),
                    ),
                };
                let pictures = self
                    .protobuf::<CompressedVideo>(&topics::camera_video(&name))
                    .into_iter()
                    .map(|(ns, v)| (ns, v.data.to_vec()))
                    .collect();
                Some(RecordedCamera {
                    name,
                    info,
                    pictures,
                })
            })
            .collect()
    }

    pub fn read(path: &Path) -> Result<Self, ReplayError> {
        let shown = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|source| ReplayError::Read {
            path: shown.clone(),
            source,
        })?;
        Self::from_bytes(&bytes).map_err(|e| match e {
            ReplayError::NotMcap { why, .. } => ReplayError::NotMcap { path: shown, why },
            other => other,
        })
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ReplayError> {
        let not_mcap = |why: String| ReplayError::NotMcap {
            path: "the recording".into(),
            why,
        };
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(not_mcap("no MCAP magic at the start".into()));
        }
        let mut out = Self::default();
        let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
        for r in Records::new(bytes) {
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
        let robot = self.robot().ok();
        self.protobuf::<JointStates>(which.topic())
            .into_iter()
            .filter_map(|(t, m)| Some((t, joints_from_states(robot.as_ref(), &m)?)))
            .collect()
    }

    /// The robot the recording was made with (its description is stored in the metadata).
    pub fn robot(&self) -> Result<Robot, ReplayError> {
        match self.metadata.get("vcr").and_then(|m| m.get("robot_toml")) {
            Some(text) => Robot::from_toml_str(text).map_err(ReplayError::Robot),
            None => Robot::builtin().map_err(ReplayError::Robot),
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
pub struct RecordingSummary {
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

pub fn summarize(path: &Path, rec: &Recording) -> Result<RecordingSummary, ReplayError> {
    let robot = rec.robot()?;
    let truth = rec.joints(JointStatesTopic::Truth);
    let (t0, t1) = rec.time_range_ns().unwrap_or((0, 0));
    let dropped: Vec<(u64, crate::RecorderMsg)> = rec.json(topics::RECORDER);
    Ok(RecordingSummary {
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
            .json::<crate::SafetyMsg>(topics::SAFETY)
            .iter()
            .filter(|(_, m)| m.requested_rates.is_none())
            .count(),
        prediction_error: tip_error(&robot, &rec.joints(JointStatesTopic::Predicted), &truth),
        delayed_error: tip_error(&robot, &rec.joints(JointStatesTopic::Real), &truth),
    })
}

/// The summary as the text `vcrd replay` prints.
pub fn text(s: &RecordingSummary) -> String {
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

    /// Found by `cargo xtask fuzz` (target `replay`): a record whose length field claims 7 EB
    /// made the reader abort on the allocation. It is read up to there instead.
    #[test]
    fn a_record_whose_length_lies_is_where_reading_stops() {
        let bytes = include_bytes!("../tests/fixtures/chunk_size_lies.mcap");
        let r = Recording::from_bytes(bytes).unwrap();
        let why = r.truncated.unwrap();
        assert!(why.contains("exceeds limit"), "{why}");
    }
}
