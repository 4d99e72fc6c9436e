//! Recording to MCAP, and reading recordings back (`replay`). The control, link and main threads hand fixed-size [`Record`]s to
//! one `vcr-record` thread through a bounded queue (never blocking, counting what it had to
//! drop); that thread turns them into Foxglove's well-known schemas and logs them to one
//! Foxglove context, whose sinks are the MCAP file and, when enabled, the WebSocket server.
//! The file is flushed every second (a finished chunk each time), so a killed daemon leaves
//! a file readable up to the last second before it.

mod messages;
pub mod replay;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::time::Duration;

use control::records::{LogLevel, Record, RecordSender};
use foxglove::{McapCompression, McapWriteOptions};
use kinematics::Robot;

pub use messages::{
    CommandMsg, ContactsMsg, GraspMsg, JOINT_NAMES, JointStatesTopic, LoopMsg, MarkerMsg,
    RecorderMsg, RobotDescriptionMsg, SafetyMsg, TelemetryMsg, TruthBrickMsg, WorldMsg,
    joints_from_states, parse_hex, reason_names, topics,
};

/// Why a recording could not start.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{what} {path}: {source}")]
    Io {
        what: &'static str,
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{what}: {source}")]
    Foxglove {
        what: &'static str,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("starting the recorder thread: {0}")]
    Thread(#[source] std::io::Error),
}

/// Where a recording goes and what else is served.
#[derive(Clone, Debug)]
pub struct RecorderOptions {
    /// The MCAP file; `None` records nothing to disk (live view only).
    pub path: Option<PathBuf>,
    pub queue_len: usize,
    pub flush_interval_s: f64,
    /// The robot's URDF, stored in the file (attachment and `/robot_description`).
    pub urdf: String,
    /// The configuration the session ran with and the robot description (TOML), stored as
    /// metadata.
    pub config_toml: String,
    pub robot_toml: String,
    /// The fleet's machine the session drove (`site-a/exc-3`), where it drove one.
    pub machine: Option<String>,
    /// Unix time of daemon time zero, ns.
    pub epoch_ns: u64,
    /// Where the newest state goes for the rendered display, when it runs.
    pub latest: Option<control::records::Latest>,
}

/// What the recorder did, for the run summary.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct RecorderSummary {
    pub path: Option<PathBuf>,
    pub messages: u64,
    pub dropped: u64,
    /// The first write error, after which the file was closed (control carried on).
    pub error: Option<String>,
}

/// The running recorder thread.
#[derive(Debug)]
pub struct Recorder {
    pub sender: RecordSender,
    thread: std::thread::JoinHandle<RecorderSummary>,
    ctx: Arc<foxglove::Context>,
}

/// Where the MCAP bytes go: a file, or in tests a writer that fails on cue.
pub trait RecordTarget: std::io::Write + std::io::Seek + Send {}
impl<T: std::io::Write + std::io::Seek + Send> RecordTarget for T {}

type FileSink = foxglove::McapWriterHandle<Box<dyn RecordTarget>>;

/// MCAP options: zstd chunks; the flush every second ends a chunk anyway.
fn write_options() -> McapWriteOptions {
    McapWriteOptions::new()
        .compression(Some(McapCompression::Zstd))
        .chunk_size(Some(4 << 20))
        .profile("")
}

/// Creates the file (never over an existing one), or says clearly why it cannot.
fn create_file(path: &Path) -> Result<Box<dyn RecordTarget>, RecordError> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|source| RecordError::Io {
            what: "creating the recording folder",
            path: dir.display().to_string(),
            source,
        })?;
    }
    let f = std::fs::File::create_new(path).map_err(|source| RecordError::Io {
        what: "cannot record to",
        path: path.display().to_string(),
        source,
    })?;
    Ok(Box::new(std::io::BufWriter::new(f)))
}

impl Recorder {
    /// Opens the file (errors here stop the daemon before the machine moves) and starts the
    /// `vcr-record` thread.
    pub fn start(robot: Robot, options: RecorderOptions) -> Result<Self, RecordError> {
        let target = match &options.path {
            Some(p) => Some(create_file(p)?),
            None => None,
        };
        Self::start_with(robot, options, target)
    }

    /// As [`Recorder::start`], writing to `target` instead of the options' path.
    pub fn start_with(
        robot: Robot,
        options: RecorderOptions,
        target: Option<Box<dyn RecordTarget>>,
    ) -> Result<Self, RecordError> {
        let ctx = foxglove::Context::new();
        let file = match target {
            Some(t) => Some(
                ctx.mcap_writer_with_options(write_options())
                    .create(t)
                    .map_err(|source| RecordError::Foxglove {
                        what: "starting the recording",
                        source,
                    })?,
            ),
            None => None,
        };
        if let Some(f) = &file {
            write_header(f, &options).map_err(|source| RecordError::Foxglove {
                what: "writing the recording's header",
                source,
            })?;
        }
        let (sender, rx) = RecordSender::channel(options.queue_len.max(1));
        let dropped = sender.drop_counter();
        let writer = messages::Writer::new(&ctx, robot, options.epoch_ns, &options.urdf).map_err(
            |source| RecordError::Foxglove {
                what: "setting up the recorded channels",
                source,
            },
        )?;
        let thread = std::thread::Builder::new()
            .name("vcr-record".into())
            .spawn(move || record_loop(writer, file, &options, &rx, &dropped))
            .map_err(RecordError::Thread)?;
        Ok(Self {
            sender,
            thread,
            ctx,
        })
    }

    /// The context the recorded channels live in (the live server serves it).
    pub fn context(&self) -> &Arc<foxglove::Context> {
        &self.ctx
    }

    /// Closes the queue, writes what is left and the file's summary.
    pub fn finish(self) -> RecorderSummary {
        let Self { sender, thread, .. } = self;
        drop(sender);
        thread.join().unwrap_or_else(|_| RecorderSummary {
            error: Some("the recorder thread panicked".into()),
            ..RecorderSummary::default()
        })
    }
}

fn write_header(f: &FileSink, o: &RecorderOptions) -> Result<(), foxglove::FoxgloveError> {
    f.attach(&foxglove::McapAttachment {
        log_time: o.epoch_ns,
        create_time: o.epoch_ns,
        name: "robot.urdf".into(),
        media_type: "application/xml".into(),
        data: std::borrow::Cow::Borrowed(o.urdf.as_bytes()),
    })?;
    let meta = [
        ("vcrd_version", env!("CARGO_PKG_VERSION").to_owned()),
        ("config", o.config_toml.clone()),
        ("robot_toml", o.robot_toml.clone()),
    ]
    .into_iter()
    .chain(o.machine.clone().map(|m| ("machine", m)))
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    f.write_metadata("vcr", meta)
}

fn record_loop(
    mut out: messages::Writer,
    mut file: Option<FileSink>,
    options: &RecorderOptions,
    rx: &Receiver<Record>,
    dropped: &AtomicU64,
) -> RecorderSummary {
    let mut summary = RecorderSummary {
        path: options.path.clone(),
        ..RecorderSummary::default()
    };
    let flush_every = Duration::from_secs_f64(options.flush_interval_s.clamp(0.05, 60.0));
    let mut last_flush = std::time::Instant::now();
    let mut last_dropped = 0;
    loop {
        match control::records::next_record(rx) {
            Ok(Some(r)) => {
                if let (Record::Tick(t), Some(latest)) = (&r, &options.latest)
                    && let Ok(mut slot) = latest.try_lock()
                {
                    *slot = Some(*t);
                }
                out.write(&r);
                summary.messages += 1;
            }
            Ok(None) => {}
            Err(control::records::Closed) => break,
        }
        if last_flush.elapsed() >= flush_every {
            last_flush = std::time::Instant::now();
            let d = dropped.load(Ordering::Relaxed);
            if d != last_dropped {
                out.recorder_dropped(d);
                last_dropped = d;
            }
            if let Some(f) = &file
                && let Err(e) = f.flush()
            {
                // Reported once; the file is closed and control carries on.
                let text = format!(
                    "recording stopped: writing {}: {}",
                    path_text(options),
                    with_causes(&e)
                );
                report(&text);
                out.log(LogLevel::Error, &text);
                summary.error = Some(text);
                file = None;
            }
        }
    }
    summary.dropped = dropped.load(Ordering::Relaxed);
    out.recorder_dropped(summary.dropped);
    if let Some(f) = file
        && let Err(e) = f.close()
    {
        let text = format!("closing {}: {}", path_text(options), with_causes(&e));
        report(&text);
        summary.error.get_or_insert(text);
    }
    summary
}

fn path_text(o: &RecorderOptions) -> String {
    o.path
        .as_ref()
        .map_or_else(|| "the recording".into(), |p| p.display().to_string())
}

/// An error with its causes, so that "no space left on device" is not lost.
fn with_causes(e: &dyn std::error::Error) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

fn report(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "error: {text}");
}

/// The default recording path: `recordings/vcr-YYYYMMDD-HHMMSS.mcap` (UTC).
pub fn default_path(dir: &Path, epoch_ns: u64) -> PathBuf {
    let secs = (epoch_ns / 1_000_000_000) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let (y, m, d) = civil_from_days(days);
    dir.join(format!(
        "vcr-{y:04}{m:02}{d:02}-{:02}{:02}{:02}.mcap",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    ))
}

/// Days since 1970-01-01 to a Gregorian date (Howard Hinnant's algorithm).
fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

/// Unix time now, ns.
pub fn unix_now_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use control::records::TickRecord;

    #[test]
    fn default_names_carry_the_utc_date_and_time() {
        // 2026-12-13 22:14:46 UTC
        let p = default_path(Path::new("r"), 1_797_200_086 * 1_000_000_000);
        assert_eq!(p, Path::new("r/vcr-20261213-221446.mcap"));
    }

    /// Takes `room` bytes, then fails as a full disk does.
    struct FillingDisk {
        room: usize,
        file: std::io::Cursor<Vec<u8>>,
    }

    impl std::io::Write for FillingDisk {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            if self.file.get_ref().len() + b.len() > self.room {
                return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
            }
            self.file.write(b)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl std::io::Seek for FillingDisk {
        fn seek(&mut self, p: std::io::SeekFrom) -> std::io::Result<u64> {
            self.file.seek(p)
        }
    }

    #[test]
    fn a_full_disk_is_reported_and_the_queue_keeps_draining() {
        let robot = Robot::builtin().unwrap();
        let options = RecorderOptions {
            path: None,
            queue_len: 64,
            flush_interval_s: 0.05,
            urdf: "<robot name=\"x\"/>".into(),
            config_toml: String::new(),
            robot_toml: String::new(),
            machine: None,
            epoch_ns: 1,
            latest: None,
        };
        let disk = FillingDisk {
            room: 8 * 1024,
            file: std::io::Cursor::new(Vec::new()),
        };
        let r = Recorder::start_with(robot.clone(), options, Some(Box::new(disk))).unwrap();
        let q = robot.home();
        // Two seconds of ticks at 500 Hz, sent as the control loop sends them.
        for k in 0..1000u64 {
            r.sender.send(Record::Tick(TickRecord {
                t_us: k * 2000,
                virtual_q: Some(q),
                predicted_q: Some(q),
                real_q: Some(q),
                ..TickRecord::default()
            }));
            std::thread::sleep(Duration::from_micros(2000));
        }
        let s = r.finish();
        let e = s.error.expect("the full disk was reported");
        assert!(e.contains("recording stopped"), "{e}");
        assert!(e.contains("No space left on device"), "{e}");
        // After the failure the records were still taken off the queue, not left to block it.
        assert!(s.dropped < 50, "dropped {}", s.dropped);
        assert_eq!(s.messages + s.dropped, 1000);
    }
}
