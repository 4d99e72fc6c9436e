//! The report's figures: Fig. 5 renders of the virtual robot beside the real one, the
//! fingertip trajectories and the display-against-machine plot (plotters).

use collision::scene::base_from_brick;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Vector3};
use record::replay::at;

use crate::ExperimentError;
use crate::analysis::Series;

const FIG5_CAMERA: &str = "orbit:70,28,3.4";

/// The paper's Fig. 5 at one instant: the virtual robot (left) beside the real one (right).
pub fn render_instant(
    renderer: &mut render::Renderer,
    robot: &Robot,
    series: &Series,
    t_s: f64,
) -> Result<render::Image, ExperimentError> {
    let t = series.t0_ns + (t_s * 1e9) as u64;
    // From the front and to the side: both the pick-up and the scheduled spot in view.
    let camera: render::CameraName = FIG5_CAMERA.parse().map_err(ExperimentError::Invalid)?;
    let frame = |q: &MachineJoints, brick: Option<Isometry3<f64>>| render::FrameSpec {
        width: 480,
        height: 360,
        msaa_samples: 4,
        camera,
        joints_rad: robot.chain_angles(q),
        opening_rad: q.opening_rad,
        ghost: None,
        bricks: brick.into_iter().collect(),
    };
    let v = at(&series.virtual_q, t)
        .ok_or_else(|| ExperimentError::Invalid("no virtual robot at this instant".into()))?;
    let r = at(&series.real_q, t)
        .ok_or_else(|| ExperimentError::Invalid("no real robot at this instant".into()))?;
    // The virtual brick keeps the yaw it lies across the swing plane with.
    let vb = at(&series.virtual_brick, t)
        .map(|p| base_from_brick(&[p[0], p[1], p[2], control::scenario::across_swing_plane(p)]));
    let rb = at(&series.real_brick, t).map(base_from_brick);
    let left = render::render_frame(renderer, robot, &frame(v, vb))?;
    let right = render::render_frame(renderer, robot, &frame(r, rb))?;
    let (w, h) = (left.width as usize, left.height as usize);
    let mut rgba = vec![0u8; 2 * w * h * 4];
    for y in 0..h {
        let row = &mut rgba[y * 2 * w * 4..(y + 1) * 2 * w * 4];
        row[..w * 4].copy_from_slice(&left.rgba[y * w * 4..(y + 1) * w * 4]);
        row[w * 4..].copy_from_slice(&right.rgba[y * w * 4..(y + 1) * w * 4]);
    }
    Ok(render::Image {
        width: 2 * left.width,
        height: left.height,
        rgba,
    })
}

static FONT: &[u8] = include_bytes!("../../../assets/fonts/DejaVuSans.ttf");

pub fn register_font() {
    use plotters::style::FontStyle;
    // Registering twice only replaces the same font.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
}

/// Writes a caption at the top of each half of a side-by-side picture; returns the PNG.
pub fn label_halves(
    image: &render::Image,
    left: &str,
    right: &str,
) -> Result<Vec<u8>, ExperimentError> {
    use plotters::prelude::*;
    let (w, h) = (image.width, image.height);
    let mut rgb: Vec<u8> = image
        .rgba
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        let style = ("sans-serif", 18).into_font().color(&BLACK);
        root.draw_text(left, &style, (12, 10)).map_err(plot_error)?;
        root.draw_text(right, &style, (w as i32 / 2 + 12, 10))
            .map_err(plot_error)?;
        root.present().map_err(plot_error)?;
    }
    encode_rgb(w, h, &rgb)
}

fn encode_rgb(width: u32, height: u32, rgb: &[u8]) -> Result<Vec<u8>, ExperimentError> {
    let rgba: Vec<u8> = rgb
        .chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect();
    Ok(render::Image {
        width,
        height,
        rgba,
    }
    .to_png()?)
}

/// Fingertip x, y, z over time: virtual, real, D-H theory; the instants marked.
pub fn plot_trajectories(series: &Series, title: &str) -> Result<Vec<u8>, ExperimentError> {
    use plotters::prelude::*;
    let (w, h) = (960u32, 720u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let root = root.titled(title, ("sans-serif", 22)).map_err(plot_error)?;
        let panels = root.split_evenly((3, 1));
        let t_max = series
            .real_tip
            .last()
            .map_or(1.0, |(t, _)| *t)
            .max(series.virtual_tip.last().map_or(1.0, |(t, _)| *t));
        for (k, (panel, axis)) in panels.iter().zip(["x", "y", "z"]).enumerate() {
            let values = series
                .virtual_tip
                .iter()
                .chain(&series.real_tip)
                .map(|(_, p)| p[k]);
            let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                (a.min(v), b.max(v))
            });
            let pad = ((hi - lo) * 0.1).max(0.01);
            let mut chart = ChartBuilder::on(panel)
                .margin(8)
                .x_label_area_size(28)
                .y_label_area_size(60)
                .build_cartesian_2d(0.0..t_max, (lo - pad)..(hi + pad))
                .map_err(plot_error)?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc(format!("tip {axis} (m)"))
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(plot_error)?;
            for (t, name) in &series.instants {
                chart
                    .draw_series(LineSeries::new(
                        [(*t, lo - pad), (*t, hi + pad)],
                        RGBColor(120, 120, 120).stroke_width(1),
                    ))
                    .map_err(plot_error)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        name.clone(),
                        (*t, hi + 0.5 * pad),
                        ("sans-serif", 13),
                    )))
                    .map_err(plot_error)?;
            }
            let line =
                |s: &[(f64, [f64; 3])]| s.iter().map(|(t, p)| (*t, p[k])).collect::<Vec<_>>();
            let tracks = [
                (&series.dh_tip, "theoretical D-H model (eqs. 1-5)", BLACK, 4),
                (
                    &series.virtual_tip,
                    "virtual robot",
                    RGBColor(30, 110, 220),
                    2,
                ),
                (
                    &series.real_tip,
                    "real (simulated) robot",
                    RGBColor(230, 120, 20),
                    2,
                ),
            ];
            for (track, name, colour, width) in tracks {
                chart
                    .draw_series(LineSeries::new(line(track), colour.stroke_width(width)))
                    .map_err(plot_error)?
                    .label(name)
                    .legend(move |(x, y)| {
                        PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(width))
                    });
            }
            if k == 0 {
                chart
                    .configure_series_labels()
                    .label_font(("sans-serif", 13))
                    .background_style(WHITE.mix(0.8))
                    .border_style(BLACK)
                    .position(SeriesLabelPosition::UpperRight)
                    .draw()
                    .map_err(plot_error)?;
            }
        }
        root.present().map_err(plot_error)?;
    }
    encode_rgb(w, h, &buf)
}

pub type Track = [(f64, [f64; 3])];

/// Fingertip distance of each shown track against the real machine's, over time.
pub fn plot_disagreement(runs: &[(&str, &Track, &Track)]) -> Result<Vec<u8>, ExperimentError> {
    use plotters::prelude::*;
    let (w, h) = (960u32, 360u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let gap = |shown: &Track, real: &Track| -> Vec<(f64, f64)> {
        real.iter()
            .filter_map(|(t, r)| {
                let i = shown.partition_point(|(tv, _)| tv < t);
                let (_, v) = shown.get(i.min(shown.len().checked_sub(1)?))?;
                let d = (Vector3::from(*v) - Vector3::from(*r)).norm();
                Some((*t, d * 1e3))
            })
            .collect()
    };
    let curves: Vec<(&str, Vec<(f64, f64)>)> = runs
        .iter()
        .map(|(n, shown, real)| (*n, gap(shown, real)))
        .collect();
    let t_max = curves
        .iter()
        .flat_map(|(_, c)| c.last().map(|(t, _)| *t))
        .fold(1.0, f64::max);
    let y_max = curves
        .iter()
        .flat_map(|(_, c)| c.iter().map(|(_, v)| *v))
        .fold(1.0, f64::max);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Fingertip on the operator's display against the real machine's",
                ("sans-serif", 18),
            )
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..t_max, 0.0..y_max * 1.05)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("distance (mm)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(plot_error)?;
        let colours = [
            RGBColor(30, 110, 220),
            RGBColor(200, 40, 40),
            RGBColor(20, 150, 60),
        ];
        // The display: the virtual robot with the predictor, the delayed telemetry without.
        for ((name, c), colour) in curves.iter().zip(colours) {
            chart
                .draw_series(LineSeries::new(c.iter().copied(), colour.stroke_width(2)))
                .map_err(plot_error)?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        draw_legend(&mut chart)?;
        root.present().map_err(plot_error)?;
    }
    encode_rgb(w, h, &buf)
}

/// The series' legend, boxed in the top-right corner, as every plot here has it.
fn draw_legend<'a, DB, X, Y>(
    chart: &mut plotters::chart::ChartContext<
        'a,
        DB,
        plotters::coord::cartesian::Cartesian2d<X, Y>,
    >,
) -> Result<(), ExperimentError>
where
    DB: plotters::prelude::DrawingBackend + 'a,
    X: plotters::coord::ranged1d::Ranged,
    Y: plotters::coord::ranged1d::Ranged,
{
    use plotters::prelude::*;
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 13))
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_error)
}

fn plot_error<E: std::fmt::Debug>(e: E) -> ExperimentError {
    ExperimentError::Plot(format!("{e:?}"))
}

/// One display's task times over delay: (one-way delay ms, mean s, standard deviation s).
#[derive(Clone, Debug, Default)]
pub struct TaskTimes {
    /// The virtual robot shown (predictor on), or the delayed telemetry.
    pub predictor: bool,
    /// On the detailed plant (drawn dashed), or the nominal one.
    pub detailed: bool,
    /// Round trip (s), mean and standard deviation of the task time (s).
    pub points: Vec<(f64, f64, f64)>,
}

/// Task time against the link's round trip, for each display and plant: the mean with a bar
/// of ± one standard deviation, over the completed runs.
pub fn plot_sweep(lines: &[TaskTimes]) -> Result<Vec<u8>, ExperimentError> {
    use plotters::prelude::*;
    let (w, h) = (960u32, 480u32);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    let all = || lines.iter().flat_map(|l| l.points.iter());
    let x_max = all().map(|p| p.0).fold(0.5, f64::max);
    let y_max = all().map(|p| p.1 + p.2).fold(10.0, f64::max);
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_error)?;
        let mut chart = ChartBuilder::on(&root)
            .caption("Task time against round trip", ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(-0.1..x_max * 1.05, 0.0..y_max * 1.1)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .x_desc("round trip (s)")
            .y_desc("task time (s)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(plot_error)?;
        for l in lines {
            let colour = match (l.predictor, l.detailed) {
                (true, false) => RGBColor(20, 150, 60),
                (true, true) => RGBColor(90, 200, 120),
                (false, false) => RGBColor(200, 40, 40),
                (false, true) => RGBColor(240, 130, 60),
            };
            let name = format!(
                "{}, {} plant",
                if l.predictor {
                    "virtual robot shown (predictor on)"
                } else {
                    "delayed telemetry shown"
                },
                if l.detailed { "detailed" } else { "nominal" }
            );
            // The detailed plant's points sit a little to the right, so both bars show.
            let dx = if l.detailed { 0.03 } else { 0.0 };
            chart
                .draw_series(LineSeries::new(
                    l.points.iter().map(|(x, m, _)| (*x + dx, *m)),
                    colour.stroke_width(2),
                ))
                .map_err(plot_error)?
                .label(name)
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            chart
                .draw_series(l.points.iter().map(|(x, m, sd)| {
                    PathElement::new(
                        [(*x + dx, m - sd), (*x + dx, m + sd)],
                        colour.stroke_width(2),
                    )
                }))
                .map_err(plot_error)?;
        }
        draw_legend(&mut chart)?;
        root.present().map_err(plot_error)?;
    }
    encode_rgb(w, h, &buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_sweep_plot_draws_both_displays_as_a_png() {
        register_font();
        let line = |predictor, detailed, slope| TaskTimes {
            predictor,
            detailed,
            points: [0.0, 0.5, 2.0]
                .map(|rtt| (rtt, 50.0 + slope * rtt, 3.0))
                .to_vec(),
        };
        let png = plot_sweep(&[line(true, false, 0.5), line(false, true, 20.0)]).unwrap();
        let image = render::Image::from_png(&png).unwrap();
        assert_eq!((image.width, image.height), (960, 480));
        // Not a blank page: the two series' colours are drawn.
        let has = |r: u8, g: u8, b: u8| image.rgba.chunks_exact(4).any(|p| p[..3] == [r, g, b]);
        assert!(has(20, 150, 60) && has(240, 130, 60));
    }
}
