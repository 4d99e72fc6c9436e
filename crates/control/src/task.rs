//! The paper's task as trips, for the station's default run and the experiment alike: the
//! scripted operator picks the brick up where the display shows it (the world registered
//! from depth where the site has a sensor), puts it on the scheduled spot, and — where more
//! trips are wanted — brings it back where it was found, and so on. Each trip is planned
//! when it starts, on the brick as then seen, and judged once the brick has come to rest:
//! how far from its spot the site then shows it, and how long the trip took.

use kinematics::{MachineJoints, Robot};
use nalgebra::Vector3;
use serde::Serialize;

use crate::operator::OperatorInput;
use crate::scenario::{Act, Cycle, Scenario, ScenarioError, ScenarioOperator};

/// How far from where a trip expects it a brick is still taken as the trip's brick (m): a
/// registration's correction is tens of millimetres, another brick is further.
pub const BRICK_SEARCH_M: f64 = 0.25;

/// The world as the operator's display shows it.
#[derive(Clone, Copy, Debug)]
pub struct SeenWorld<'a> {
    /// Each brick: x, y, z (m, base frame), yaw (rad).
    pub bricks: &'a [[f64; 4]],
    /// The bricks are the site's, registered from depth (not only the configuration's).
    pub registered: bool,
}

/// When the first trip is planned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FirstPlan {
    /// At once, on the bricks as shown.
    AtOnce,
    /// Once the world registered from depth is shown, or after this long without it (s).
    OnRegistration { give_up_s: f64 },
}

/// One trip: from where the brick was seen to its spot.
#[derive(Clone, Debug, Serialize)]
pub struct Trip {
    /// From 1.
    pub number: u32,
    /// Where the brick was seen when the trip was planned (m, base frame).
    pub from_m: [f64; 3],
    /// Where it is to be put.
    pub to_m: [f64; 3],
    /// From the trip's first input to its last step's end; none where it was abandoned.
    pub task_time_s: Option<f64>,
    /// The brick's distance from `to_m` as the display showed it once at rest; none where no
    /// brick was seen near the spot, or the trip was the last one wanted (its judge is
    /// whoever asked for it: the experiment reads the site's truth).
    pub brick_error_m: Option<f64>,
    /// The step that timed out, where one did.
    pub abandoned_at: Option<&'static str>,
}

/// The trip under way.
#[derive(Debug)]
struct Planned {
    operator: ScenarioOperator,
    trip: Trip,
    started_s: Option<f64>,
}

/// Where the loop stands.
#[derive(Debug)]
enum Stage {
    /// Before the first plan.
    Waiting {
        since_s: Option<f64>,
    },
    Going(Box<Planned>),
    /// A trip ended at this time; the brick is let come to rest before it is judged.
    Settling {
        trip: Trip,
        since_s: f64,
    },
    /// Nothing more to do: every wanted trip ended, one was abandoned, or the brick is lost.
    Over,
}

/// The scripted operator working trip after trip.
#[derive(Debug)]
pub struct TaskLoop {
    scenario: Scenario,
    robot: Robot,
    /// `None`: for as long as the run lasts.
    trips_wanted: Option<u32>,
    first: FirstPlan,
    stage: Stage,
    trips: Vec<Trip>,
    /// The first trip's start: where later trips bring the brick back to.
    home_m: Option<[f64; 3]>,
    /// Move-and-wait cycles of the trips before the current one.
    cycles: Vec<Cycle>,
}

fn position(b: &[f64; 4]) -> Vector3<f64> {
    Vector3::new(b[0], b[1], b[2])
}

/// The brick nearest `near` within [`BRICK_SEARCH_M`].
pub fn brick_near(bricks: &[[f64; 4]], near: &[f64; 3]) -> Option<[f64; 4]> {
    let at = Vector3::from(*near);
    bricks
        .iter()
        .map(|b| (b, (position(b) - at).norm()))
        .filter(|(_, d)| *d <= BRICK_SEARCH_M)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(b, _)| *b)
}

impl TaskLoop {
    /// The scenario's task (its brick, its spot, its operator), `trips_wanted` times or for
    /// ever; the scenario is checked by planning its first trip as configured.
    pub fn new(
        scenario: &Scenario,
        robot: &Robot,
        trips_wanted: Option<u32>,
        first: FirstPlan,
    ) -> Result<Self, ScenarioError> {
        ScenarioOperator::new(scenario, robot)?;
        Ok(Self {
            scenario: scenario.clone(),
            robot: robot.clone(),
            trips_wanted,
            first,
            stage: Stage::Waiting { since_s: None },
            trips: Vec::new(),
            home_m: None,
            cycles: Vec::new(),
        })
    }

    /// The trips that have ended, judged.
    pub fn trips(&self) -> &[Trip] {
        &self.trips
    }

    /// The step of the trip under way, if one is.
    pub fn step_name(&self) -> Option<&'static str> {
        match &self.stage {
            Stage::Going(p) => p.operator.step_name(),
            _ => None,
        }
    }

    /// The trip under way (its number and step, or what the operator waits for), if any.
    pub fn doing(&self) -> Option<(u32, &'static str)> {
        match &self.stage {
            Stage::Going(p) => p.operator.step_name().map(|s| (p.trip.number, s)),
            Stage::Settling { trip, .. } => Some((trip.number, "settle")),
            Stage::Waiting { .. } => Some((1, "locate")),
            Stage::Over => None,
        }
    }

    /// The human operator's move-and-wait cycles, every trip's.
    pub fn cycles(&self) -> Vec<Cycle> {
        let mut all = self.cycles.clone();
        if let Stage::Going(p) = &self.stage {
            all.extend_from_slice(p.operator.cycles());
        }
        all
    }

    /// The display lag the HUD shows (s), for a human operator's timing.
    pub fn set_shown_lag_s(&mut self, lag_s: f64) {
        if let Stage::Going(p) = &mut self.stage {
            p.operator.set_shown_lag_s(lag_s);
        }
    }

    /// Plans trip `number` from the brick seen near `expected` to `to`.
    fn plan(&mut self, number: u32, seen: [f64; 3], to: [f64; 3], lag_s: f64) -> Act {
        let mut s = self.scenario.clone();
        s.brick_m = seen;
        s.place_m = to;
        match ScenarioOperator::new(&s, &self.robot) {
            Ok(mut operator) => {
                operator.set_shown_lag_s(lag_s);
                self.stage = Stage::Going(Box::new(Planned {
                    operator,
                    trip: Trip {
                        number,
                        from_m: seen,
                        to_m: to,
                        task_time_s: None,
                        brick_error_m: None,
                        abandoned_at: None,
                    },
                    started_s: None,
                }));
                Act::Input(OperatorInput::hold())
            }
            Err(_) => self.over("plan"),
        }
    }

    /// Ends the loop, the trip under way (if any) abandoned at `step`.
    fn over(&mut self, step: &'static str) -> Act {
        self.stage = Stage::Over;
        Act::Abandoned(step)
    }

    /// The operator at `t_s`, looking at the displayed robot `shown` and world `world`.
    /// Never `Done` while more trips are wanted; `Abandoned` once, when a step times out,
    /// a trip cannot be planned, or the brick is not seen where it should be; then holding.
    pub fn act(
        &mut self,
        t_s: f64,
        shown: Option<&MachineJoints>,
        world: &SeenWorld<'_>,
        lag_s: f64,
    ) -> Act {
        match &mut self.stage {
            Stage::Over => match self.trips.last() {
                Some(t) if t.abandoned_at.is_none() => Act::Done,
                _ => Act::Input(OperatorInput::hold()),
            },
            Stage::Waiting { since_s } => {
                let since = *since_s.get_or_insert(t_s);
                let ready = match self.first {
                    FirstPlan::AtOnce => true,
                    FirstPlan::OnRegistration { give_up_s } => {
                        world.registered || t_s - since >= give_up_s
                    }
                };
                if !ready || shown.is_none() {
                    return Act::Input(OperatorInput::hold());
                }
                let configured = self.scenario.brick_m;
                let seen = brick_near(world.bricks, &configured)
                    .map_or(configured, |b| [b[0], b[1], b[2]]);
                self.home_m = Some(seen);
                self.plan(1, seen, self.scenario.place_m, lag_s)
            }
            Stage::Going(p) => {
                let started = *p.started_s.get_or_insert(t_s);
                match p.operator.act(t_s, shown) {
                    Act::Done => {
                        let mut trip = p.trip.clone();
                        trip.task_time_s = Some(t_s - started);
                        self.cycles.extend_from_slice(p.operator.cycles());
                        let last = self.trips_wanted.is_some_and(|n| trip.number >= n);
                        if last {
                            self.trips.push(trip);
                            self.stage = Stage::Over;
                            return Act::Done;
                        }
                        self.stage = Stage::Settling { trip, since_s: t_s };
                        Act::Input(OperatorInput::hold())
                    }
                    Act::Abandoned(step) => {
                        let mut trip = p.trip.clone();
                        trip.abandoned_at = Some(step);
                        self.cycles.extend_from_slice(p.operator.cycles());
                        self.trips.push(trip);
                        self.over(step)
                    }
                    other => other,
                }
            }
            Stage::Settling { trip, since_s } => {
                if t_s - *since_s < self.scenario.settle_s {
                    return Act::Input(OperatorInput::hold());
                }
                let mut trip = trip.clone();
                let found = brick_near(world.bricks, &trip.to_m);
                trip.brick_error_m =
                    found.map(|b| (position(&b) - Vector3::from(trip.to_m)).norm());
                let number = trip.number + 1;
                self.trips.push(trip);
                let Some(b) = found else {
                    return self.over("find the brick");
                };
                // Back and forth: odd trips to the scheduled spot, even ones home.
                let to = if number % 2 == 1 {
                    self.scenario.place_m
                } else {
                    self.home_m.unwrap_or(self.scenario.brick_m)
                };
                self.plan(number, [b[0], b[1], b[2]], to, lag_s)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_brick_is_taken_only_near_where_it_is_expected() {
        let bricks = [[1.2, 0.0, 0.04, 1.6], [0.6, 0.0, -1.0, 0.5]];
        assert_eq!(brick_near(&bricks, &[1.2, 0.0, 0.0]), Some(bricks[0]));
        assert_eq!(brick_near(&bricks, &[0.6, 0.0, -1.04]), Some(bricks[1]));
        assert_eq!(brick_near(&bricks, &[0.0, 0.0, 1.2]), None);
    }
}
