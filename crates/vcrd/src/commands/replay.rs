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
