//! The link report's figure: four panels over the run's time, with rate control and without;
//! and the series it draws, as the runs' summaries give them.

use std::path::Path;

use plotters::prelude::*;
use serde_json::Value;

/// The radio's timeline: (t_s, field) for each 100 ms.
pub(crate) fn timeline(s: &Value, field: &str) -> Vec<(f64, f64)> {
    s["sim_link"]["radio"]["timeline"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| Some((p["t_s"].as_f64()?, p[field].as_f64()?)))
                .collect()
        })
        .unwrap_or_default()
}

/// The pictures shown in each 100 ms, all cameras together.
fn pictures(s: &Value) -> Vec<(f64, f64)> {
    s["sim_link"]["radio"]["timeline"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| {
                    let n = p["pictures"]
                        .as_array()?
                        .iter()
                        .filter_map(Value::as_f64)
                        .sum();
                    Some((p["t_s"].as_f64()?, n))
                })
                .collect()
        })
        .unwrap_or_default()
}

/// Rate control's estimate over time.
pub(crate) fn estimate(s: &Value) -> Vec<(f64, f64)> {
    s["sim_link"]["rate_control"]["trace"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| Some((p["t_s"].as_f64()?, p["estimate_kbit_s"].as_f64()?)))
                .collect()
        })
        .unwrap_or_default()
}

/// The series the plot draws of one run.
struct LinkSeries {
    rate: Vec<(f64, f64)>,
    estimate: Vec<(f64, f64)>,
    queue: Vec<(f64, f64)>,
    telemetry: Vec<(f64, f64)>,
    pictures: Vec<(f64, f64)>,
}

impl LinkSeries {
    fn of(s: &Value) -> Self {
        Self {
            rate: timeline(s, "rate_kbit_s"),
            estimate: estimate(s),
            queue: timeline(s, "queue_ms"),
            telemetry: timeline(s, "telemetry_delay_ms"),
            pictures: pictures(s),
        }
    }
}

/// A line of a panel: its label, colour and points.
type PlotLine<'a> = (&'a str, RGBColor, &'a [(f64, f64)]);

/// One panel: `lines` (label, colour, points) in `area`, titled `title`, y from 0 to `y_max`.
fn panel(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    title: &str,
    y_max: f64,
    lines: &[PlotLine<'_>],
) -> anyhow::Result<()> {
    let t_max = lines
        .iter()
        .flat_map(|(_, _, p)| p.iter().map(|(t, _)| *t))
        .fold(1.0, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(8)
        .x_label_area_size(28)
        .y_label_area_size(52)
        .build_cartesian_2d(0.0..t_max, 0.0..y_max)?;
    chart.configure_mesh().x_desc("s").draw()?;
    for (label, colour, points) in lines {
        let c = *colour;
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|(t, y)| (*t, y.min(y_max))),
                c,
            ))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

/// Draws the figure of the runs `on` (rate control) and `off` (fixed rate) to `path`.
pub fn draw(path: &Path, on: &Value, off: &Value) -> anyhow::Result<()> {
    // The SVG's text is laid out with the font's metrics.
    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the plot's font"))?;
    let (a, b) = (LinkSeries::of(on), LinkSeries::of(off));
    let (on_c, off_c, link_c) = (RGBColor(31, 119, 180), RGBColor(214, 39, 40), BLACK);
    let root = SVGBackend::new(path, (900, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((4, 1));
    panel(
        &areas[0],
        "uplink rate and the estimate (kbit/s)",
        5000.0,
        &[
            ("radio", link_c, &a.rate),
            ("estimate (rate control)", on_c, &a.estimate),
        ],
    )?;
    panel(
        &areas[1],
        "radio queue, longest wait in each 100 ms (ms)",
        600.0,
        &[
            ("rate control", on_c, &a.queue),
            ("fixed rate", off_c, &b.queue),
        ],
    )?;
    panel(
        &areas[2],
        "telemetry delay, longest in each 100 ms (ms)",
        1000.0,
        &[
            ("rate control", on_c, &a.telemetry),
            ("fixed rate", off_c, &b.telemetry),
        ],
    )?;
    panel(
        &areas[3],
        "pictures shown in each 100 ms, both cameras",
        6.0,
        &[
            ("rate control", on_c, &a.pictures),
            ("fixed rate", off_c, &b.pictures),
        ],
    )?;
    root.present()?;
    Ok(())
}
