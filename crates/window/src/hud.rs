//! The HUD's content, without drawing it: delays and link state, safety with its reasons in
//! words, deadman, e-stop, mode, recording, loop timing and prediction error, each line with
//! a level that picks its colour.

use std::sync::{Arc, Mutex};

use control::operator::Mode;
use control::records::TickRecord;
use control::safety::Reasons;

/// What the daemon's main thread knows once a second, for the HUD.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HudStatus {
    pub late_p99_us: f64,
    pub late_max_us: f64,
    pub telemetry: u64,
    pub commands_dropped: u64,
    /// Where the run records, if it does, and what the recorder's full queue refused.
    pub recording: Option<String>,
    pub recorder_dropped: u64,
    /// The predicted fingertip against the simulated machine's truth (mm), where it exists.
    pub prediction_error_mm: Option<f64>,
    /// Why the machine was lost, if it was.
    pub robot_lost: Option<String>,
    /// The site's registered world: its objects and residuals, recent changes, warnings.
    /// Written by the thread that receives it as each depth frame's registration arrives.
    pub world: Vec<Line>,
    /// The scripted task's trip and step, and its last trip's result. Written by the input
    /// thread as the step changes.
    pub task: Vec<Line>,
    /// The machine's uplink as its rate control sees it, in words, where that is known.
    pub uplink: Option<String>,
}

/// The main thread writes it, the window reads it.
pub type StatusSlot = Arc<Mutex<HudStatus>>;

/// How a line is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LineLevel {
    Ok,
    Notice,
    Alarm,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    pub label: &'static str,
    pub value: String,
    pub level: LineLevel,
}

fn line(label: &'static str, value: impl Into<String>, level: LineLevel) -> Line {
    Line {
        label,
        value: value.into(),
        level,
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or_else(|| "measuring".to_owned(), |v| format!("{v:.0} ms"))
}

/// The safety state in words: every reason that holds, never a bit mask.
pub fn safety_words(tick: &TickRecord) -> (String, LineLevel) {
    let reasons = tick.decision.reasons;
    if tick.estop_latched {
        return (
            "E-STOP latched: reset with the deadman released".into(),
            LineLevel::Alarm,
        );
    }
    if reasons.is_empty() {
        return ("clear".into(), LineLevel::Ok);
    }
    let words: Vec<&str> = reasons.words().collect();
    let stopping = reasons.intersects(Reasons::NEEDS_REARM | Reasons::REARM | Reasons::COLLISION);
    let level = if tick.link_alarm || stopping {
        LineLevel::Alarm
    } else {
        LineLevel::Notice
    };
    (words.join("; "), level)
}

/// The HUD's lines for the newest tick (none before the first) and the latest status.
pub fn lines(tick: Option<&TickRecord>, status: &HudStatus) -> Vec<Line> {
    let mut out = Vec::with_capacity(10);
    if let Some(why) = &status.robot_lost {
        out.push(line("machine", format!("LOST: {why}"), LineLevel::Alarm));
    }
    let Some(t) = tick else {
        out.push(line(
            "state",
            "waiting for the control loop",
            LineLevel::Notice,
        ));
        return out;
    };
    out.push(line(
        "delay",
        format!("up {} · down {}", ms(t.uplink_ms), ms(t.downlink_ms)),
        LineLevel::Ok,
    ));
    out.push(if t.link_alarm {
        line("link", "LOST: machine held", LineLevel::Alarm)
    } else if t.real_q.is_none() {
        line("link", "no telemetry yet", LineLevel::Notice)
    } else {
        line("link", "ok", LineLevel::Ok)
    });
    if let Some(u) = &status.uplink {
        out.push(line("uplink", u.clone(), LineLevel::Ok));
    }
    let (words, level) = safety_words(t);
    out.push(line("safety", words, level));
    let released = t.decision.reasons.intersects(Reasons::DEADMAN);
    out.push(if released {
        line("deadman", "released", LineLevel::Notice)
    } else {
        line("deadman", "held", LineLevel::Ok)
    });
    out.push(line(
        "mode",
        match t.mode {
            Mode::Joint => "joint",
            Mode::Cartesian => "Cartesian",
        },
        LineLevel::Ok,
    ));
    out.push(line(
        "grasp",
        if t.grasped {
            "holding a brick".to_owned()
        } else {
            format!("open · {} contacts", t.contacts)
        },
        LineLevel::Ok,
    ));
    out.push(match &status.recording {
        Some(path) if status.recorder_dropped > 0 => line(
            "recording",
            format!("{path} ({} records dropped)", status.recorder_dropped),
            LineLevel::Alarm,
        ),
        Some(path) => line("recording", path.clone(), LineLevel::Ok),
        None => line("recording", "off", LineLevel::Notice),
    });
    out.push(line(
        "loop",
        format!(
            "late p99 {:.0} µs · max {:.0} µs",
            status.late_p99_us, status.late_max_us
        ),
        LineLevel::Ok,
    ));
    // The predictor's own estimate, from telemetry (any machine), then the simulator's truth.
    let estimate = t.uncertainty_mm.map(|u| format!("± {u:.1} mm"));
    let truth = status
        .prediction_error_mm
        .map(|e| format!("{e:.1} mm from truth"));
    let said: Vec<String> = estimate.into_iter().chain(truth).collect();
    if !said.is_empty() {
        out.push(line("prediction", said.join(" · "), LineLevel::Ok));
    }
    out.extend(status.task.iter().cloned());
    out.extend(status.world.iter().cloned());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safety_is_said_in_words_with_every_reason_and_never_as_a_mask() {
        let mut t = TickRecord::default();
        t.decision.reasons = Reasons::DEADMAN | Reasons::SOFT_LIMIT;
        let (words, level) = safety_words(&t);
        assert_eq!(words, "deadman released; slowing at a joint limit");
        assert_eq!(level, LineLevel::Notice);
        t.decision.reasons = Reasons::LINK | Reasons::REARM;
        t.link_alarm = true;
        let (words, level) = safety_words(&t);
        assert!(words.contains("link to the machine lost") && words.contains("press it again"));
        assert_eq!(level, LineLevel::Alarm);
        t.estop_latched = true;
        assert!(safety_words(&t).0.starts_with("E-STOP latched"));
        // Every reason has words, none of them hex or a bare number.
        for (bit, name, _) in Reasons::DESCRIBED {
            t.estop_latched = false;
            t.decision.reasons = bit;
            let (w, _) = safety_words(&t);
            assert!(
                !w.is_empty() && !w.contains("0x") && w != name,
                "{name}: {w}"
            );
        }
    }

    #[test]
    fn the_lines_name_the_link_recording_and_loss() {
        let t = TickRecord {
            uplink_ms: Some(251.4),
            ..TickRecord::default()
        };
        let status = HudStatus {
            recording: Some("runs/a.mcap".into()),
            recorder_dropped: 3,
            robot_lost: Some("the simulated robot stopped".into()),
            ..HudStatus::default()
        };
        let l = lines(Some(&t), &status);
        let get = |label| l.iter().find(|x| x.label == label).cloned();
        assert_eq!(
            get("delay").map(|x| x.value),
            Some("up 251 ms · down measuring".into())
        );
        assert_eq!(get("link").map(|x| x.level), Some(LineLevel::Notice));
        assert_eq!(get("recording").map(|x| x.level), Some(LineLevel::Alarm));
        assert_eq!(get("machine").map(|x| x.level), Some(LineLevel::Alarm));
        assert_eq!(lines(None, &HudStatus::default()).len(), 1);
        assert!(get("prediction").is_none(), "nothing to say yet");
    }

    #[test]
    fn the_uplink_line_is_there_where_rate_control_runs() {
        let t = TickRecord::default();
        let status = HudStatus {
            uplink: Some("2.90 Mbit/s, queue 4 ms, cameras site 800, cab 800 kbit/s".into()),
            ..HudStatus::default()
        };
        let l = lines(Some(&t), &status);
        let u = l.iter().find(|x| x.label == "uplink").unwrap();
        assert!(u.value.starts_with("2.90 Mbit/s"), "{u:?}");
        assert!(
            !lines(Some(&t), &HudStatus::default())
                .iter()
                .any(|x| x.label == "uplink")
        );
    }

    #[test]
    fn the_prediction_line_gives_the_predictors_estimate_beside_the_truth() {
        let t = TickRecord {
            uncertainty_mm: Some(4.26),
            ..TickRecord::default()
        };
        let status = HudStatus {
            prediction_error_mm: Some(3.9),
            ..HudStatus::default()
        };
        let l = lines(Some(&t), &status);
        let p = l.iter().find(|x| x.label == "prediction").unwrap();
        assert_eq!(p.value, "± 4.3 mm · 3.9 mm from truth");
    }
}
