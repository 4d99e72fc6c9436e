//! What the window draws, from one tick: the virtual robot solid with its clearance and grasp
//! cues, the predicted and the delayed real machine as ghosts (each can be hidden), the bricks,
//! the work surface and the predicted path.

use assets::palette::{self, Material};
use control::records::TickRecord;
use control::safety::SafetyConfig;
use kinematics::{MachineJoints, Robot};
use render::content::{self, Item};

use crate::path::PredictedPath;

/// What the operator chose to see.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Toggles {
    pub predicted: bool,
    pub real: bool,
    pub path: bool,
    /// The picture-in-picture gripper close-up.
    pub close_up: bool,
    /// How the robots are drawn over a camera's picture.
    pub overlay: crate::OverlayStyle,
}

impl Default for Toggles {
    fn default() -> Self {
        Self {
            predicted: true,
            real: true,
            path: true,
            close_up: true,
            overlay: crate::OverlayStyle::Outline,
        }
    }
}

/// Amber where a part enters a slow-down zone, red where the guard stops it.
const AMBER: [f32; 3] = [1.0, 0.55, 0.0];
const RED: [f32; 3] = [0.92, 0.08, 0.05];
/// The fingers while they hold a brick.
const HOLDING: [f32; 3] = [0.15, 0.75, 0.25];
const TRAIL_RADIUS_M: f64 = 0.006;

/// A part's colour at a closeness: its own when clear, amber from the slow-down zone on,
/// red at the stop.
pub fn cue_color(own: [f32; 4], closeness: f64) -> [f32; 4] {
    if closeness <= 0.0 {
        return own;
    }
    if closeness >= 1.0 {
        return [RED[0], RED[1], RED[2], own[3]];
    }
    let k = closeness as f32;
    let hue: [f32; 3] = core::array::from_fn(|i| AMBER[i] + (RED[i] - AMBER[i]) * k);
    [hue[0], hue[1], hue[2], own[3]]
}

fn paint(items: &mut [Item], meshes: &[usize], f: impl Fn(Material) -> Material) {
    for item in items.iter_mut().filter(|i| meshes.contains(&i.mesh)) {
        item.material = f(item.material);
    }
}

fn robot(robot: &Robot, q: &MachineJoints, ghost: Option<Material>, out: &mut Vec<Item>) {
    let start = out.len();
    content::robot_items(
        robot,
        &robot.chain_angles(q),
        q.opening_rad,
        ghost.is_some(),
        out,
    );
    if let Some(m) = ghost {
        for item in &mut out[start..] {
            item.material = m;
        }
    }
}

/// A ghost whose every link lies this close to the solid robot's is not drawn: it would give
/// way to it everywhere (the renderer lets an overlay within 10 mm yield), so drawing it would
/// be work for nothing — two robots' worth of blended pixels in software, each frame the
/// machine agrees with the model.
const COINCIDE_M: f64 = 0.002;

/// The frame origins that place a robot's parts: the chain's, the lower fingertip's and the
/// fixed plate's.
fn origins(f: &kinematics::RobotFrames) -> [nalgebra::Vector3<f64>; 7] {
    let c = &f.chain;
    [
        c[0].translation.vector,
        c[1].translation.vector,
        c[2].translation.vector,
        c[3].translation.vector,
        c[4].translation.vector,
        f.base_from_lower_tip.translation.vector,
        f.base_from_fixed_plate.translation.vector,
    ]
}

/// Whether the robot at `q` lies within [`COINCIDE_M`] of the one whose part origins are
/// `solid`, link by link.
fn coincides(robot: &Robot, solid: &[nalgebra::Vector3<f64>; 7], q: &MachineJoints) -> bool {
    origins(&robot.frames_at(q))
        .iter()
        .zip(solid)
        .all(|(p, s)| (p - s).norm() < COINCIDE_M)
}

/// How opaque the virtual robot is over a camera's picture: a phantom, through which the
/// machine in the picture shows.
const PHANTOM_ALPHA: f32 = 0.55;

/// The items of one frame; `over_video`: drawn over a camera's picture of the site, which
/// shows the work surface, the bricks and the delayed machine itself, with the virtual robot
/// as a phantom (outlined, translucent, or not at all, as `toggles.overlay` says).
pub fn items(
    robot_model: &Robot,
    tick: &TickRecord,
    path: Option<&PredictedPath>,
    toggles: Toggles,
    safety: &SafetyConfig,
    over_video: bool,
    out: &mut Vec<Item>,
) {
    out.clear();
    if !over_video {
        content::world_items(&tick.bricks[..usize::from(tick.brick_count)], out);
    }
    if over_video && toggles.overlay == crate::OverlayStyle::None {
        return;
    }
    let outlined = over_video && toggles.overlay == crate::OverlayStyle::Outline;
    let mut phantom = 0..0;
    let solid_q = tick.virtual_q.or(tick.predicted_q).or(tick.real_q);
    // A ghost that coincides with the opaque robot would not show: the robot's depth hides it.
    // Over a picture the phantom is translucent and writes no depth, so every ghost shows.
    let solid = solid_q
        .filter(|_| !over_video)
        .map(|s| origins(&robot_model.frames_at(&s)));
    let shows = |q: &MachineJoints| solid.is_none_or(|s| !coincides(robot_model, &s, q));
    if let Some(q) = solid_q {
        let start = out.len();
        robot(
            robot_model,
            &q,
            outlined.then_some(palette::PHANTOM_OUTLINE),
            out,
        );
        phantom = start..out.len();
        // Clearances exist only where the machine's pose is known.
        let (gripper, arm) = if tick.predicted_q.is_some() {
            control::safety::guard_closeness(&tick.clearances, safety)
        } else {
            (0.0, 0.0)
        };
        let solid = &mut out[start..];
        paint(solid, &content::GRIPPER_MESHES, |m| Material {
            color: cue_color(m.color, gripper),
            ..m
        });
        paint(solid, &[content::ARM_MESH], |m| Material {
            color: cue_color(m.color, arm),
            ..m
        });
        if tick.grasped {
            paint(solid, &content::FINGER_MESHES, |m| Material {
                color: [HOLDING[0], HOLDING[1], HOLDING[2], m.color[3]],
                ..m
            });
        }
        if over_video && !outlined {
            for item in solid.iter_mut() {
                item.material.color[3] = PHANTOM_ALPHA;
            }
        }
    }
    if toggles.predicted
        && let Some(q) = tick.predicted_q
        && shows(&q)
    {
        if outlined {
            robot(robot_model, &q, Some(palette::PREDICTED_OUTLINE), out);
            // The phantom last, over the predicted machine where the two agree: it is what
            // the operator drives.
            out[phantom.start..].rotate_left(phantom.len());
        } else {
            robot(robot_model, &q, Some(palette::PREDICTED), out);
        }
    }
    if toggles.real
        && !outlined
        && let Some(q) = tick.real_q
        && shows(&q)
    {
        robot(robot_model, &q, Some(palette::GHOST), out);
    }
    if outlined {
        for item in out.iter_mut() {
            item.outline = true;
        }
    }
    if toggles.path
        && let Some(p) = path
    {
        content::polyline_items(&p.in_flight, TRAIL_RADIUS_M, palette::TRAIL_IN_FLIGHT, out);
        content::polyline_items(&p.ahead, TRAIL_RADIUS_M, palette::TRAIL_AHEAD, out);
    }
}

#[cfg(test)]
#[allow(clippy::float_cmp)] // colours are copied, not computed, where compared exactly
mod tests {
    use super::*;
    use control::safety::closeness;

    #[test]
    fn a_part_turns_amber_in_the_slow_zone_and_red_at_the_stop() {
        let own = palette::PAINT.color;
        assert_eq!(cue_color(own, closeness(0.10, 0.06, 0.005)), own);
        let amber = cue_color(own, closeness(0.059, 0.06, 0.005));
        assert!(amber[0] > 0.99 && (amber[1] - 0.55).abs() < 0.02);
        assert_eq!(cue_color(own, closeness(0.001, 0.06, 0.005))[..3], RED);
        assert_eq!(closeness(f64::NAN, 0.06, 0.005), 0.0);
    }

    #[test]
    fn the_gripper_near_the_surface_is_cued_and_the_arm_is_not() {
        let safety = SafetyConfig::default();
        let mut tick = TickRecord::default();
        tick.clearances.gripper_surface_m = 0.004;
        tick.clearances.arm_surface_m = 1.0;
        tick.clearances.arm_base_m = 1.0;
        for c in [
            &mut tick.clearances.gripper_boom_m,
            &mut tick.clearances.gripper_arm_m,
            &mut tick.clearances.gripper_base_m,
        ] {
            *c = 1.0;
        }
        assert_eq!(
            control::safety::guard_closeness(&tick.clearances, &safety),
            (1.0, 0.0)
        );

        let r = Robot::builtin().expect("the built-in robot loads");
        tick.virtual_q = Some(MachineJoints::default());
        tick.predicted_q = tick.virtual_q;
        let mut out = Vec::new();
        items(
            &r,
            &tick,
            None,
            Toggles::default(),
            &safety,
            false,
            &mut out,
        );
        // The solid robot comes before the ghosts.
        let colour = |mesh| {
            out.iter()
                .find(|i| i.mesh == mesh)
                .map(|i| i.material.color)
        };
        assert_eq!(colour(5).map(|c| [c[0], c[1], c[2]]), Some(RED));
        assert_eq!(colour(content::ARM_MESH), Some(palette::PAINT.color));
    }

    /// The items of `tick` without a path, under the default safety distances.
    fn drawn(r: &Robot, tick: &TickRecord, t: Toggles, over_video: bool) -> Vec<Item> {
        let mut out = Vec::new();
        items(
            r,
            tick,
            None,
            t,
            &SafetyConfig::default(),
            over_video,
            &mut out,
        );
        out
    }

    /// A tick with all three robots at `q`, clear of everything.
    fn agreeing(q: MachineJoints) -> TickRecord {
        TickRecord {
            virtual_q: Some(q),
            predicted_q: Some(q),
            real_q: Some(q),
            clearances: collision::Clearances::FAR,
            ..TickRecord::default()
        }
    }

    #[test]
    fn ghosts_and_the_path_follow_the_toggles() {
        let r = Robot::builtin().expect("the built-in robot loads");
        // The machine lags the model: both ghosts stand out from the solid robot.
        let mut tick = agreeing(MachineJoints::default());
        let lagging = MachineJoints {
            boom_rad: 0.05,
            ..MachineJoints::default()
        };
        tick.predicted_q = Some(lagging);
        tick.real_q = Some(lagging);
        let path = PredictedPath {
            in_flight: vec![
                nalgebra::Point3::origin(),
                nalgebra::Point3::new(0.1, 0.0, 0.0),
            ],
            ahead: vec![],
        };
        let safety = SafetyConfig::default();
        let count = |t: Toggles| {
            let mut out = Vec::new();
            items(&r, &tick, Some(&path), t, &safety, false, &mut out);
            out
        };
        let all = count(Toggles::default());
        let none = count(Toggles {
            predicted: false,
            real: false,
            path: false,
            close_up: false,
            ..Toggles::default()
        });
        let ghosts = |v: &[Item], m: Material| v.iter().filter(|i| i.material == m).count();
        assert!(ghosts(&all, palette::PREDICTED) > 0 && ghosts(&all, palette::GHOST) > 0);
        assert_eq!(
            ghosts(&none, palette::PREDICTED) + ghosts(&none, palette::GHOST),
            0
        );
        assert_eq!(ghosts(&all, palette::TRAIL_IN_FLIGHT), 1);
        assert_eq!(ghosts(&none, palette::TRAIL_IN_FLIGHT), 0);
    }

    #[test]
    fn over_video_the_robots_are_outlines_the_phantom_on_top_and_the_delayed_one_left_out() {
        let r = Robot::builtin().expect("the built-in robot loads");
        let tick = agreeing(MachineJoints::default());
        let over = |overlay| {
            let t = Toggles {
                overlay,
                ..Toggles::default()
            };
            drawn(&r, &tick, t, true)
        };
        let outlined = over(crate::OverlayStyle::Outline);
        assert!(!outlined.is_empty() && outlined.iter().all(|i| i.outline));
        let colours: Vec<Material> = outlined.iter().map(|i| i.material).collect();
        assert!(
            !colours.contains(&palette::GHOST),
            "the picture shows the delayed robot"
        );
        let half = colours.len() / 2;
        assert!(
            colours[..half]
                .iter()
                .all(|m| *m == palette::PREDICTED_OUTLINE)
        );
        assert!(
            colours[half..]
                .iter()
                .all(|m| *m == palette::PHANTOM_OUTLINE)
        );
        let shaded = over(crate::OverlayStyle::Shaded);
        assert!(shaded.iter().all(|i| !i.outline));
        assert!(
            shaded.iter().any(|i| i.material == palette::GHOST),
            "over the picture the phantom hides no ghost"
        );
        let model = drawn(&r, &tick, Toggles::default(), false);
        assert!(
            !model.iter().any(|i| i.material == palette::GHOST),
            "over the model's view a ghost that coincides with the solid robot is left out"
        );
        assert!(over(crate::OverlayStyle::None).is_empty());
    }
}
