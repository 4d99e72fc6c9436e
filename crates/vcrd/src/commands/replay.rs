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
        let options = live::replay::FrameOptions {
            fps: a.fps,
            width: a.width,
            height: a.height,
            camera: a.camera,
        };
        let n = live::replay::render_frames(&rec, &options, dir)?;
        out.push_str(&format!("\nrendered {n} frames to {}", dir.display()));
    }
    if a.live {
        let n = live::replay::serve_live(&rec, a.live_port, a.speed)?;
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
    let (robot, ticks) = live::replay::ticks(rec)?;
    let timeline = window::timeline::Timeline::new(ticks)
        .ok_or_else(|| anyhow::anyhow!("the recording holds no robot state to play"))?;
    let config = window::WindowConfig::default();
    let options = window::WindowOptions {
        camera: a.camera,
        thread_setup: Some(crate::rt::display_priority),
        ..config.options(
            format!("vcr replay — {}", a.file.display()),
            control::safety::SafetyConfig::default(),
            a.screenshot.clone(),
        )
    };
    let w = window::start(robot, options, window::Source::Replay(timeline), None)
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
    Ok(serde_json::to_string_pretty(
        &serde_json::json!({ "display": summary }),
    )?)
}
