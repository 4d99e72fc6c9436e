//! The paper's section IV end to end (`vcrd experiment`). Runs a scenario through the whole
//! system — the scripted operator, the daemon with its predictor and safety, the conditioned
//! link, the simulated machine as its own process, collision and grasp — once with the
//! predictor and once without, then reads both recordings back and writes `report.md`, its
//! figures and `summary.json`.

pub mod eval;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;

use control::records::Marker;
use control::scenario::{INSTANTS, Scenario};
use record::replay::{Recording, at, nearest, tip_error};
use record::{JointStatesTopic, MarkerMsg, TruthBrickMsg, topics};

/// Where a scenario is read and its report written, and what is run.
#[derive(Clone, Debug)]
pub struct Options {
    pub scenario: PathBuf,
    /// Where the report, figures, recordings and summary go.
    pub out: PathBuf,
    /// Also run with the predictor off.
    pub baseline: bool,
    /// Make the figures (renders and plots), not only the numbers.
    pub figures: bool,
    /// Re-make the report from the recordings already in `out`, without running.
    pub reuse: bool,
}

/// One run the experiment asks of the daemon: the scenario's operator, link and brick, the
/// predictor on or off, recorded to `recording`. The runner returns once the run has ended.
#[derive(Clone, Copy, Debug)]
pub struct RunRequest<'a> {
    pub scenario: &'a Scenario,
    pub scenario_path: &'a Path,
    pub recording: &'a Path,
    pub predictor: bool,
}

/// One instant of the task, once settled: the virtual robot against the real one.
#[derive(Clone, Debug, Serialize)]
pub struct InstantResult {
    pub name: String,
    pub t_s: f64,
    pub virtual_tip_m: [f64; 3],
    pub real_tip_m: [f64; 3],
    pub position_difference_m: f64,
    /// Angle of the rotation between the two gripper frames (0T5).
    pub attitude_difference_deg: f64,
}

/// What one run did.
#[derive(Clone, Debug, Serialize)]
pub struct RunResult {
    pub predictor: bool,
    pub completed: bool,
    pub duration_s: f64,
    pub instants: Vec<InstantResult>,
    /// Where the real (simulated) brick came to rest, and how far from the scheduled spot.
    pub brick_final_m: Option<[f64; 4]>,
    pub brick_error_m: Option<f64>,
    /// The same for the virtual scene's brick.
    pub virtual_brick_error_m: Option<f64>,
    /// The theoretical D-H model (the matrix product of eqs. 1–5) against the virtual robot's
    /// closed form, over the whole run.
    pub dh_vs_virtual_max_m: f64,
    pub tip_disagreement_rms_m: f64,
    pub prediction_error_rms_mm: Option<f64>,
    pub recording: PathBuf,
}

#[derive(Debug, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub completed: bool,
    pub brick_error_m: Option<f64>,
    /// Virtual against real fingertip, settled, at each of the three instants.
    pub tip_disagreement_m: Vec<f64>,
    pub tolerances: control::scenario::Tolerances,
    pub passed: bool,
    pub predictor_on: RunResult,
    pub predictor_off: Option<RunResult>,
}

fn dh_tip(robot: &Robot, q: &MachineJoints) -> Matrix4<f64> {
    kinematics::chain::base_from_upper_tip_product(&robot.chain_angles(q), robot.offsets_m())
}

/// Samples further than this from an instant are not that instant's.
const INSTANT_TOLERANCE_NS: u64 = 50_000_000;

/// Reads a run's recording back and scores it.
pub fn analyse(
    s: &Scenario,
    recording: &Path,
    predictor: bool,
) -> anyhow::Result<(RunResult, Series)> {
    let rec = Recording::read(recording)?;
    let robot = rec.robot()?;
    let virt = rec.joints(JointStatesTopic::Virtual);
    let truth = rec.joints(JointStatesTopic::Truth);
    let (t0, t1) = rec.time_range_ns().context("the recording is empty")?;
    let markers = rec.json::<MarkerMsg>(topics::SCENARIO);
    let completed = markers.iter().any(|(_, m)| m.event == Marker::Done);
    let mut instants = Vec::new();
    for (t, m) in markers.iter().filter(|(_, m)| m.event == Marker::Instant) {
        let (Some(v), Some(r)) = (
            nearest(&virt, *t, INSTANT_TOLERANCE_NS),
            nearest(&truth, *t, INSTANT_TOLERANCE_NS),
        ) else {
            continue;
        };
        let (pv, pr) = (robot.base_from_upper_tip(v), robot.base_from_upper_tip(r));
        let d = pv.translation.vector - pr.translation.vector;
        let relative: Rotation3<f64> = pv.rotation.inverse() * pr.rotation;
        instants.push(InstantResult {
            name: m.name.clone(),
            t_s: (t - t0) as f64 * 1e-9,
            virtual_tip_m: pv.translation.vector.into(),
            real_tip_m: pr.translation.vector.into(),
            position_difference_m: d.norm(),
            attitude_difference_deg: relative.angle().to_degrees(),
        });
    }
    let brick = rec.json::<TruthBrickMsg>(topics::TRUTH_BRICK);
    let brick_final = brick.last().map(|(_, b)| b.brick);
    let place = Vector3::from(s.place_m);
    let brick_error = brick_final.map(|b| (Vector3::new(b[0], b[1], b[2]) - place).norm());
    let contacts = rec.json::<record::ContactsMsg>(topics::CONTACTS);
    let virtual_brick_error = contacts
        .last()
        .and_then(|(_, c)| c.bricks_m.first().copied())
        .map(|b| (Vector3::from(b) - place).norm());
    let dh_vs_virtual_max_m = virt
        .iter()
        .map(|(_, q)| {
            let a = robot.base_from_upper_tip(q).translation.vector;
            let m = dh_tip(&robot, q);
            (a - Vector3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)])).norm()
        })
        .fold(0.0, f64::max);
    let tip_disagreement_rms_m =
        tip_error(&robot, &virt, &truth).map_or(f64::NAN, |e| e.rms_mm * 1e-3);
    let summary = record::replay::summarize(recording, &rec)?;
    let series = Series::from(&robot, &rec, t0, predictor);
    Ok((
        RunResult {
            predictor,
            completed,
            duration_s: (t1 - t0) as f64 * 1e-9,
            instants,
            brick_final_m: brick_final,
            brick_error_m: brick_error,
            virtual_brick_error_m: virtual_brick_error,
            dh_vs_virtual_max_m,
            tip_disagreement_rms_m,
            prediction_error_rms_mm: summary.prediction_error.map(|e| e.rms_mm),
            recording: recording.to_owned(),
        },
        series,
    ))
}

/// Fingertip trajectories over time, for the plots and the renders.
#[derive(Debug, Default)]
pub struct Series {
    t0_ns: u64,
    pub virtual_tip: Vec<(f64, [f64; 3])>,
    pub real_tip: Vec<(f64, [f64; 3])>,
    pub dh_tip: Vec<(f64, [f64; 3])>,
    /// What the operator's display showed: the virtual robot, or with the predictor off the
    /// delayed telemetry.
    pub display_tip: Vec<(f64, [f64; 3])>,
    /// The predictor's estimate of where the machine is now.
    pub predicted_tip: Vec<(f64, [f64; 3])>,
    virtual_q: Vec<(u64, MachineJoints)>,
    real_q: Vec<(u64, MachineJoints)>,
    virtual_brick: Vec<(u64, [f64; 3])>,
    real_brick: Vec<(u64, [f64; 4])>,
    instants: Vec<(f64, String)>,
}

impl Series {
    fn from(robot: &Robot, rec: &Recording, t0: u64, predictor: bool) -> Self {
        let s = |t: u64| (t - t0) as f64 * 1e-9;
        let virtual_q = rec.joints(JointStatesTopic::Virtual);
        let shown = rec.joints(if predictor {
            JointStatesTopic::Virtual
        } else {
            JointStatesTopic::Real
        });
        let real_q = rec.joints(JointStatesTopic::Truth);
        let xyz = |p: &kinematics::Pose| p.translation.vector.into();
        Self {
            t0_ns: t0,
            virtual_tip: virtual_q
                .iter()
                .map(|(t, q)| (s(*t), xyz(&robot.base_from_upper_tip(q))))
                .collect(),
            real_tip: real_q
                .iter()
                .map(|(t, q)| (s(*t), xyz(&robot.base_from_upper_tip(q))))
                .collect(),
            display_tip: shown
                .iter()
                .map(|(t, q)| (s(*t), xyz(&robot.base_from_upper_tip(q))))
                .collect(),
            predicted_tip: rec
                .joints(JointStatesTopic::Predicted)
                .iter()
                .map(|(t, q)| (s(*t), xyz(&robot.base_from_upper_tip(q))))
                .collect(),
            dh_tip: virtual_q
                .iter()
                .map(|(t, q)| {
                    let m = dh_tip(robot, q);
                    (s(*t), [m[(0, 3)], m[(1, 3)], m[(2, 3)]])
                })
                .collect(),
            virtual_brick: rec
                .json::<record::ContactsMsg>(topics::CONTACTS)
                .into_iter()
                .filter_map(|(t, c)| Some((t, *c.bricks_m.first()?)))
                .collect(),
            real_brick: rec
                .json::<TruthBrickMsg>(topics::TRUTH_BRICK)
                .into_iter()
                .map(|(t, b)| (t, b.brick))
                .collect(),
            instants: rec
                .json::<MarkerMsg>(topics::SCENARIO)
                .into_iter()
                .filter(|(_, m)| m.event == Marker::Instant)
                .map(|(t, m)| (s(t), m.name))
                .collect(),
            virtual_q,
            real_q,
        }
    }
}

fn brick_pose(b: [f64; 4]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(b[0], b[1], b[2]),
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), b[3]),
    )
}

const FIG5_CAMERA: &str = "orbit:70,28,3.4";

/// The paper's Fig. 5 at one instant: the virtual robot (left) beside the real one (right).
fn render_instant(
    renderer: &mut render::Renderer,
    robot: &Robot,
    series: &Series,
    t_s: f64,
) -> anyhow::Result<render::Image> {
    let t = series.t0_ns + (t_s * 1e9) as u64;
    // From the front and to the side: both the pick-up and the scheduled spot in view.
    let camera: render::CameraName = FIG5_CAMERA.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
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
    let v = at(&series.virtual_q, t).context("no virtual robot at this instant")?;
    let r = at(&series.real_q, t).context("no real robot at this instant")?;
    // The virtual brick keeps the yaw it lies across the swing plane with.
    let vb = at(&series.virtual_brick, t)
        .map(|p| brick_pose([p[0], p[1], p[2], control::scenario::across_swing_plane(p)]));
    let rb = at(&series.real_brick, t).map(|b| brick_pose(*b));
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

fn register_font() {
    use plotters::style::FontStyle;
    // Registering twice only replaces the same font.
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
}

/// Writes a caption at the top of each half of a side-by-side picture; returns the PNG.
fn label_halves(image: &render::Image, left: &str, right: &str) -> anyhow::Result<Vec<u8>> {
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

fn encode_rgb(width: u32, height: u32, rgb: &[u8]) -> anyhow::Result<Vec<u8>> {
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
fn plot_trajectories(series: &Series, title: &str) -> anyhow::Result<Vec<u8>> {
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

type Track = [(f64, [f64; 3])];

/// Fingertip distance of each shown track against the real machine's, over time.
fn plot_disagreement(runs: &[(&str, &Track, &Track)]) -> anyhow::Result<Vec<u8>> {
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
        chart
            .configure_series_labels()
            .label_font(("sans-serif", 13))
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_error)?;
        root.present().map_err(plot_error)?;
    }
    encode_rgb(w, h, &buf)
}

fn plot_error<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing a plot: {e:?}")
}

fn mm(v: Option<f64>) -> String {
    v.map_or("n/a".into(), |v| format!("{:.1} mm", v * 1e3))
}

fn report(s: &Scenario, scenario_path: &Path, summary: &Summary, figures: bool) -> String {
    let mut o = String::new();
    let on = &summary.predictor_on;
    let _ = writeln!(o, "# Experiment: {}\n", s.description);
    let _ = writeln!(
        o,
        "The paper's section IV through the whole system: a scripted operator watching the \
         display, the daemon with its predictor and safety at 500 Hz, a link of {:.0} ms each \
         way (±{:.0} ms jitter, {:.0} % loss), and the simulated machine as its own process \
         with {:.0} % parameter mismatch against the model. The machine grasps the brick for \
         real in its own collision scene: its weight loads the cylinders while it is held.\n",
        s.link.delay_ms,
        s.link.jitter_ms,
        s.link.loss * 100.0,
        s.link.mismatch * 100.0
    );
    let _ = writeln!(
        o,
        "Result: **{}** — brick placed {} from the scheduled location (tolerance {:.0} mm); \
         virtual against real fingertip after settling: {} (bound {:.0} mm).\n",
        if summary.passed { "passed" } else { "FAILED" },
        mm(summary.brick_error_m),
        s.tolerances.brick_error_m * 1e3,
        summary
            .tip_disagreement_m
            .iter()
            .map(|d| format!("{:.1} mm", d * 1e3))
            .collect::<Vec<_>>()
            .join(", "),
        s.tolerances.tip_disagreement_m * 1e3,
    );
    if figures {
        let _ = writeln!(
            o,
            "## The three instants (Fig. 5): virtual robot (left) beside the real robot (right)\n"
        );
        for name in INSTANTS {
            let _ = writeln!(o, "**{name}**\n\n![{name}](fig5_{name}.png)\n");
        }
    }
    let _ = writeln!(o, "## Differences at each instant, once settled\n");
    for run in std::iter::once(on).chain(summary.predictor_off.as_ref()) {
        let _ = writeln!(
            o,
            "Predictor {}:\n\n| instant | t (s) | virtual tip (m) | real tip (m) | position difference | attitude difference |\n| --- | --- | --- | --- | --- | --- |",
            if run.predictor { "on" } else { "off" }
        );
        for i in &run.instants {
            let f = |p: &[f64; 3]| format!("{:.4}, {:.4}, {:.4}", p[0], p[1], p[2]);
            let _ = writeln!(
                o,
                "| {} | {:.1} | {} | {} | {:.2} mm | {:.3}° |",
                i.name,
                i.t_s,
                f(&i.virtual_tip_m),
                f(&i.real_tip_m),
                i.position_difference_m * 1e3,
                i.attitude_difference_deg
            );
        }
        let _ = writeln!(o);
    }
    if figures {
        let _ = writeln!(
            o,
            "## Fingertip trajectories\n\nThe virtual robot, the real (simulated) robot and the \
             theoretical D-H model (the matrix product 0T5 = A1·A2·A3·A4·A5 on the virtual \
             robot's joints; the renderer and the daemon use the closed form, which it \
             checks: largest difference {:.1e} m).\n\n![trajectories](tip_trajectory.png)\n",
            on.dh_vs_virtual_max_m
        );
        if summary.predictor_off.is_some() {
            let _ = writeln!(
                o,
                "With the predictor off, the operator watches the delayed telemetry instead:\n\n\
                 ![trajectories, predictor off](tip_trajectory_predictor_off.png)\n\n\
                 The displayed robots against where the machine is: the virtual robot (the \
                 command, answering the sticks at once) leads the machine by the link and servo \
                 delay while moving and meets it once settled; the delayed telemetry (all an \
                 operator has without vcr) trails it by as much; the predictor's estimate of the \
                 machine now stays within a few millimetres throughout.\n\n![disagreement](tip_disagreement.png)\n"
            );
        }
    }
    let _ = writeln!(
        o,
        "## The brick and the whole run\n\n| | predictor on | predictor off |\n| --- | --- | --- |"
    );
    let off = summary.predictor_off.as_ref();
    let row = |name: &str, f: &dyn Fn(&RunResult) -> String| {
        format!(
            "| {name} | {} | {} |",
            f(on),
            off.map_or("not run".into(), f)
        )
    };
    let rows = [
        row("task completed", &|r| r.completed.to_string()),
        row("duration", &|r| format!("{:.1} s", r.duration_s)),
        row("brick at rest (x, y, z, yaw)", &|r| {
            r.brick_final_m.map_or("n/a".into(), |b| {
                format!(
                    "{:.4}, {:.4}, {:.4} m, {:.1}°",
                    b[0],
                    b[1],
                    b[2],
                    b[3].to_degrees()
                )
            })
        }),
        row("real brick from the scheduled location", &|r| {
            mm(r.brick_error_m)
        }),
        row("virtual brick from the scheduled location", &|r| {
            mm(r.virtual_brick_error_m)
        }),
        row("virtual vs real fingertip, RMS over the run", &|r| {
            format!("{:.1} mm", r.tip_disagreement_rms_m * 1e3)
        }),
        row("predicted vs real fingertip, RMS", &|r| {
            r.prediction_error_rms_mm
                .map_or("n/a".into(), |e| format!("{e:.1} mm"))
        }),
    ];
    let _ = writeln!(o, "{}\n", rows.join("\n"));
    let _ = writeln!(
        o,
        "Scheduled location: {:.4}, {:.4}, {:.4} m. Reproduce with `cargo xtask experiment` \
         (scenario `{}`); it also leaves both runs' recordings, `predictor_on.mcap` and \
         `predictor_off.mcap`, in `target/experiment/`, for Foxglove and `vcrd replay`.",
        s.place_m[0],
        s.place_m[1],
        s.place_m[2],
        scenario_path.display()
    );
    o
}

/// Runs the scenario (through `run_daemon`, once per predictor setting) and writes the report;
/// returns the summary as JSON.
pub fn run(
    a: &Options,
    run_daemon: &mut dyn FnMut(&RunRequest<'_>) -> anyhow::Result<()>,
) -> anyhow::Result<String> {
    let scenario = Scenario::load(&a.scenario)?;
    let robot = Robot::builtin()?;
    scenario.steps(&robot)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let say = |m: String| {
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr().lock(), "{m}");
    };
    let mut results = Vec::new();
    for predictor in std::iter::once(true).chain(a.baseline.then_some(false)) {
        let name = if predictor {
            "predictor_on"
        } else {
            "predictor_off"
        };
        let file = a.out.join(format!("{name}.mcap"));
        if !a.reuse {
            if file.exists() {
                std::fs::remove_file(&file)
                    .with_context(|| format!("replacing {}", file.display()))?;
            }
            say(format!("experiment: running {name} (about a minute)"));
            run_daemon(&RunRequest {
                scenario: &scenario,
                scenario_path: &a.scenario,
                recording: &file,
                predictor,
            })?;
        }
        results.push(analyse(&scenario, &file, predictor)?);
    }
    let mut results = results.into_iter();
    let (on, on_series) = results.next().context("no run")?;
    let off = results.next();
    if a.figures {
        register_font();
        let meshes = assets::Meshes::load(None)?;
        let mut renderer = render::Renderer::new(|n| meshes.get(n).cloned())?;
        for i in &on.instants {
            let image = render_instant(&mut renderer, &robot, &on_series, i.t_s)?;
            let png = label_halves(
                &image,
                &format!("virtual robot: {} (t = {:.1} s)", i.name, i.t_s),
                "real (simulated) robot",
            )?;
            std::fs::write(a.out.join(format!("fig5_{}.png", i.name)), png)?;
        }
        std::fs::write(
            a.out.join("tip_trajectory.png"),
            plot_trajectories(&on_series, "Fingertip, predictor on")?,
        )?;
        if let Some((_, off_series)) = &off {
            std::fs::write(
                a.out.join("tip_trajectory_predictor_off.png"),
                plot_trajectories(off_series, "Fingertip, predictor off")?,
            )?;
            std::fs::write(
                a.out.join("tip_disagreement.png"),
                plot_disagreement(&[
                    (
                        "predictor on: the virtual robot (the command)",
                        &on_series.display_tip,
                        &on_series.real_tip,
                    ),
                    (
                        "predictor off: the delayed telemetry",
                        &off_series.display_tip,
                        &off_series.real_tip,
                    ),
                    (
                        "predictor on: the predicted machine",
                        &on_series.predicted_tip,
                        &on_series.real_tip,
                    ),
                ])?,
            )?;
        }
    }
    let tip_disagreement_m: Vec<f64> = INSTANTS
        .iter()
        .filter_map(|n| on.instants.iter().find(|i| i.name == *n))
        .map(|i| i.position_difference_m)
        .collect();
    let t = scenario.tolerances;
    let passed = on.completed
        && on.brick_error_m.is_some_and(|e| e <= t.brick_error_m)
        && tip_disagreement_m.len() == INSTANTS.len()
        && tip_disagreement_m
            .iter()
            .all(|d| *d <= t.tip_disagreement_m);
    let summary = Summary {
        scenario: scenario.name.clone(),
        completed: on.completed,
        brick_error_m: on.brick_error_m,
        tip_disagreement_m,
        tolerances: t,
        passed,
        predictor_on: on,
        predictor_off: off.map(|(r, _)| r),
    };
    let json = serde_json::to_string_pretty(&summary)?;
    std::fs::write(a.out.join("summary.json"), &json)?;
    std::fs::write(
        a.out.join("report.md"),
        report(&scenario, &a.scenario, &summary, a.figures),
    )?;
    say(format!(
        "experiment: {} — report in {}",
        if passed { "passed" } else { "FAILED" },
        a.out.join("report.md").display()
    ));
    Ok(json)
}
