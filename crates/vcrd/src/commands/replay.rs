//! `vcrd replay`: a recording's summary, one JSON topic, its display as PNG frames, or the
//! recording served live.

pub fn run(a: &crate::args::ReplayArgs) -> anyhow::Result<String> {
    let rec = record::replay::Recording::read(&a.file)?;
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
    if a.window {
        return play_in_window(a, &rec);
    }
    let summary = record::replay::summarize(&a.file, &rec)?;
    let mut out = if a.json {
        serde_json::to_string_pretty(&summary)?
    } else {
        record::replay::text(&summary)
    };
    if let Some(dir) = &a.render {
        let options = live::playback::FrameOptions {
            fps: a.fps,
            width: a.width,
            height: a.height,
            camera: a.camera,
        };
        let n = live::playback::render_frames(&rec, &options, dir)?;
        out.push_str(&format!("\nrendered {n} frames to {}", dir.display()));
    }
    if a.live {
        let n = live::playback::serve_live(&rec, a.live_port, a.speed)?;
        out.push_str(&format!("\nserved {n} messages"));
    }
    Ok(out)
}

/// `vcrd replay FILE --window`: the recording in the operator's window with a timeline, until
/// it is closed (or `--duration` has passed); prints what the window presented.
fn play_in_window(
    a: &crate::args::ReplayArgs,
    rec: &record::replay::Recording,
) -> anyhow::Result<String> {
    if let Some(d) = a.duration
        && !(d.is_finite() && d > 0.0)
    {
        anyhow::bail!("--duration {d} must be a positive number of seconds");
    }
    let (robot, ticks) = live::playback::ticks(rec)?;
    let timeline = window::timeline::Timeline::new(ticks)
        .ok_or_else(|| anyhow::anyhow!("the recording holds no robot state to play"))?;
    let video = window::replay_video::ReplayVideo::new(recorded_cameras(rec, &robot))
        .map_err(|e| anyhow::anyhow!("the recording's video: {e}"))?;
    let config = window::WindowConfig::default();
    let options = window::WindowOptions {
        camera: a.camera,
        thread_setup: Some(station::rt::display_priority),
        ..config.options(
            format!("vcr replay — {}", a.file.display()),
            control::safety::SafetyConfig::default(),
            a.screenshot.clone(),
        )
    };
    let board = video.as_ref().map(window::replay_video::ReplayVideo::board);
    let w = window::start(
        robot,
        options,
        window::Source::Replay { timeline, video },
        None,
    )
    .map_err(|e| anyhow::anyhow!("the window: {e}"))?;
    let summary = match a.duration {
        Some(d) => {
            let end = std::time::Instant::now() + std::time::Duration::from_secs_f64(d);
            while std::time::Instant::now() < end && !w.closed() {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            w.stop()
        }
        None => w.wait(),
    }
    .map_err(|e| anyhow::anyhow!("the window: {e}"))?;
    // Each recorded camera, and how many of its pictures the window was given.
    let cameras: Vec<serde_json::Value> = board
        .map(|b| b.stats())
        .unwrap_or_default()
        .into_iter()
        .map(|(name, s)| serde_json::json!({ "name": name, "pictures": s.pictures }))
        .collect();
    Ok(serde_json::to_string_pretty(
        &serde_json::json!({ "display": summary, "video": cameras }),
    )?)
}

/// The recording's site cameras, their pictures on the ticks' clock (µs from the first
/// predicted state, as `live::playback::ticks` has it).
fn recorded_cameras(
    rec: &record::replay::Recording,
    robot: &kinematics::Robot,
) -> Vec<window::replay_video::CameraRecording> {
    let t0 = rec
        .joints(record::JointStatesTopic::Predicted)
        .first()
        .map_or(0, |(t, _)| *t);
    rec.cameras()
        .into_iter()
        .filter_map(|c| {
            let frames: Vec<(u64, Vec<u8>)> = c
                .pictures
                .into_iter()
                .map(|(ns, au)| (ns.saturating_sub(t0) / 1000, au))
                .collect();
            // The recording keeps no rate: what its pictures came at.
            let span_s = match (frames.first(), frames.last()) {
                (Some(a), Some(b)) if b.0 > a.0 => (b.0 - a.0) as f64 * 1e-6,
                _ => 1.0,
            };
            let rate_hz = (frames.len() as f64 / span_s).clamp(0.1, 60.0);
            let camera =
                site_view::camera_frames::camera_from_info(robot, &c.name, rate_hz, &c.info)?;
            Some(window::replay_video::CameraRecording { camera, frames })
        })
        .collect()
}
