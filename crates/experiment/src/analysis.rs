//! A run read back from its recording: the instants, the brick's final place, the task time,
//! and the series the figures are drawn from.

use std::path::{Path, PathBuf};

use control::records::Marker;
use control::scenario::Scenario;
use kinematics::{MachineJoints, Robot};
use nalgebra::{Matrix4, Rotation3, Vector3};
use record::replay::{Recording, nearest, tip_error};
use record::{JointStatesTopic, MarkerMsg, TruthBrickMsg, topics};
use serde::Serialize;

use crate::ExperimentError;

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
    /// From the operator's first input to the task's end (the `done` marker).
    pub task_time_s: Option<f64>,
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
pub struct ExperimentSummary {
    pub scenario: String,
    pub completed: bool,
    pub brick_error_m: Option<f64>,
    /// Virtual against real fingertip, settled, at each of the three instants.
    pub tip_disagreement_m: Vec<f64>,
    pub tolerances: control::scenario::Tolerances,
    pub passed: bool,
    pub predictor_on: RunResult,
    pub predictor_off: Option<RunResult>,
    /// The task on sites whose brick lies off the configured place, with the virtual world
    /// registered to the site from depth and without (lockstep runs).
    pub offset_site: Vec<crate::lockstep::OffsetSite>,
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
) -> Result<(RunResult, Series), ExperimentError> {
    let rec = Recording::read(recording)?;
    let robot = rec.robot()?;
    let virt = rec.joints(JointStatesTopic::Virtual);
    let truth = rec.joints(JointStatesTopic::Truth);
    let (t0, t1) = rec
        .time_range_ns()
        .ok_or_else(|| ExperimentError::Invalid("the recording is empty".into()))?;
    let markers = rec.json::<MarkerMsg>(topics::SCENARIO);
    let completed = markers.iter().any(|(_, m)| m.event == Marker::Done);
    let first_input = rec
        .json::<control::operator::OperatorInput>(topics::OPERATOR)
        .first()
        .map(|(t, _)| *t);
    let done = markers
        .iter()
        .find(|(_, m)| m.event == Marker::Done)
        .map(|(t, _)| *t);
    let task_time_s = first_input
        .zip(done)
        .map(|(a, b)| b.saturating_sub(a) as f64 * 1e-9);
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
            task_time_s,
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
    pub t0_ns: u64,
    pub virtual_tip: Vec<(f64, [f64; 3])>,
    pub real_tip: Vec<(f64, [f64; 3])>,
    pub dh_tip: Vec<(f64, [f64; 3])>,
    /// What the operator's display showed: the virtual robot, or with the predictor off the
    /// delayed telemetry.
    pub display_tip: Vec<(f64, [f64; 3])>,
    /// The predictor's estimate of where the machine is now.
    pub predicted_tip: Vec<(f64, [f64; 3])>,
    pub virtual_q: Vec<(u64, MachineJoints)>,
    pub real_q: Vec<(u64, MachineJoints)>,
    pub virtual_brick: Vec<(u64, [f64; 3])>,
    pub real_brick: Vec<(u64, [f64; 4])>,
    pub instants: Vec<(f64, String)>,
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
