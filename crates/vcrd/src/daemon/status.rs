//! The status the control thread reports once per interval, and the line the daemon prints
//! from it.

/// A snapshot the control thread hands to the main thread once per status interval.
#[derive(Clone, Copy, Debug, Default)]
pub struct Status {
    pub t_us: u64,
    pub ticks: u64,
    pub late_p99_us: f64,
    pub late_max_us: f64,
    pub uplink_ms: Option<f64>,
    pub downlink_ms: Option<f64>,
    pub offset_us: Option<f64>,
    pub predicted_tip: Option<[f64; 3]>,
    pub link_alarm: bool,
    pub estop: bool,
    pub reasons: u32,
    pub grasped: bool,
    pub clearance_m: f64,
    pub telemetry: u64,
    pub commands_dropped: u64,
    pub adaptive: bool,
    /// The predictor's running RMS fingertip error against the telemetry, mm.
    pub uncertainty_mm: Option<f64>,
    pub estimates: control::identify::Estimates,
}

/// The identification's factors, in one short field: flow gain and lag per axis.
fn identified(s: &Status) -> String {
    if !s.adaptive {
        return "nominal model".into();
    }
    let list = |f: &dyn Fn(&control::identify::AxisFactors) -> f64| {
        s.estimates
            .axes
            .iter()
            .map(|a| format!("{:.2}", f(a)))
            .collect::<Vec<_>>()
            .join(" ")
    };
    format!(
        "learnt gain {} lag {}",
        list(&|a| a.flow_gain),
        list(&|a| a.lag)
    )
}

pub fn status_line(s: &Status, err_mm: Option<f64>) -> String {
    let ms = |v: Option<f64>| v.map_or("  ?".to_owned(), |v| format!("{v:3.0}"));
    let safety = control::safety::status_text(s.reasons, s.estop, s.link_alarm);
    format!(
        "t {:6.1} s | loop {} ticks, late p99 {:.0} µs max {:.0} µs | delay up {} ms down {} ms | prediction error {}, ±{} | {} | telemetry {}, dropped commands {} | grasp {} | clearance {:.3} m | safety {}",
        s.t_us as f64 * 1e-6,
        s.ticks,
        s.late_p99_us,
        s.late_max_us,
        ms(s.uplink_ms),
        ms(s.downlink_ms),
        err_mm.map_or("n/a".into(), |e| format!("{e:.1} mm")),
        s.uncertainty_mm
            .map_or("?".into(), |e| format!("{e:.1} mm")),
        identified(s),
        s.telemetry,
        s.commands_dropped,
        if s.grasped { "holding" } else { "none" },
        s.clearance_m,
        safety,
    )
}
