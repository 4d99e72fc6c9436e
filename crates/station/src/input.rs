//! Operator input on the `vcr-input` thread: every source — the demo, a timed script, a
//! gamepad, a scenario's scripted operator — behind one trait, polled at 100 Hz by one loop
//! that hands what it reads to the control thread through a bounded queue.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

#[cfg(feature = "gamepad")]
use control::operator::Mode;
use control::operator::{InputQueue, OperatorInput, Rearm, Script, demo};
use control::records::{Marker, Record, RecordSender};
use control::scenario::Act;
use control::task::{SeenWorld, TaskLoop, Trip};
use window::hud::{Line, LineLevel, StatusSlot};
use wire::Clock as _;

use crate::warn as say_line;
use control::records::Display;

/// How often the input thread polls its source.
const POLL_PERIOD: Duration = Duration::from_millis(10);

/// What a source has this time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Poll {
    Input(OperatorInput),
    /// Nothing now (no gamepad, a script not started): the input goes stale if it lasts.
    Nothing,
    /// The source is done for good (a scenario's task ended): the daemon stops.
    Finished,
}

/// A source of operator input, polled on the input thread.
pub trait InputSource: Send {
    /// The input at `now_us` on the daemon's clock, `t_s` seconds after the source started.
    fn poll(&mut self, now_us: u64, t_s: f64) -> Poll;

    /// Where the source may record what it does (a scenario's markers); most record nothing.
    fn attach_recorder(&mut self, _record: RecordSender) {}
}

/// The built-in demo motion.
#[derive(Debug)]
pub struct DemoSource;

impl InputSource for DemoSource {
    fn poll(&mut self, _now_us: u64, t_s: f64) -> Poll {
        Poll::Input(demo(t_s))
    }
}

/// A timed script (`[input] kind = "script"`).
#[derive(Debug)]
pub struct ScriptSource(pub Script);

impl InputSource for ScriptSource {
    fn poll(&mut self, _now_us: u64, t_s: f64) -> Poll {
        self.0.at(t_s).map_or(Poll::Nothing, Poll::Input)
    }
}

/// The first connected gamepad. When it is lost nothing more is read: the input goes stale
/// and the control loop stops the machine.
#[cfg(feature = "gamepad")]
pub struct GamepadSource {
    gilrs: gilrs::Gilrs,
    mapping: control::gamepad::GamepadMapping,
    active: Option<gilrs::GamepadId>,
    mode: Mode,
    /// Where the control thread says what the joystick should make felt.
    display: Display,
    feedback: Option<crate::rumble::FeedbackDriver>,
}

#[cfg(feature = "gamepad")]
impl std::fmt::Debug for GamepadSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GamepadSource")
            .field("active", &self.active)
            .field("mode", &self.mode)
            .finish()
    }
}

#[cfg(feature = "gamepad")]
impl GamepadSource {
    pub fn new(
        gilrs: gilrs::Gilrs,
        mapping: control::gamepad::GamepadMapping,
        mode: Mode,
        display: Display,
    ) -> Self {
        let active = gilrs.gamepads().next().map(|(id, _)| id);
        match active {
            Some(id) => say_line(&format!("gamepad: using {}", gilrs.gamepad(id).name())),
            None => say_line("gamepad: none connected; the machine holds until one is"),
        }
        let mut source = Self {
            gilrs,
            mapping,
            active,
            mode,
            display,
            feedback: None,
        };
        source.attach_feedback();
        source
    }

    /// Force feedback on the active gamepad, where it has any.
    fn attach_feedback(&mut self) {
        self.feedback =
            self.active.and_then(
                |id| match crate::rumble::GilrsRumble::new(&mut self.gilrs, id) {
                    Ok(r) => {
                        say_line("gamepad: force feedback for the grip and the collision guard");
                        Some(crate::rumble::FeedbackDriver::new(Box::new(r)))
                    }
                    Err(why) => {
                        say_line(&format!("gamepad: no force feedback ({why})"));
                        None
                    }
                },
            );
    }

    fn handle(&mut self, ev: gilrs::Event) {
        match ev.event {
            gilrs::EventType::Connected if self.active.is_none() => {
                self.active = Some(ev.id);
                say_line(&format!(
                    "gamepad: connected {}",
                    self.gilrs.gamepad(ev.id).name()
                ));
                self.attach_feedback();
            }
            gilrs::EventType::Disconnected if self.active == Some(ev.id) => {
                self.active = None;
                self.feedback = None;
                say_line("gamepad: lost; stopping the machine");
            }
            gilrs::EventType::ButtonPressed(b, _)
                if b == crate::gilrs_pad::button(self.mapping.mode_toggle)
                    && self.active == Some(ev.id) =>
            {
                self.mode = match self.mode {
                    Mode::Joint => Mode::Cartesian,
                    Mode::Cartesian => Mode::Joint,
                };
                say_line(&format!("gamepad: {:?} mode", self.mode));
            }
            _ => {}
        }
    }
}

#[cfg(feature = "gamepad")]
impl InputSource for GamepadSource {
    fn poll(&mut self, _now_us: u64, _t_s: f64) -> Poll {
        while let Some(ev) = self.gilrs.next_event() {
            self.handle(ev);
        }
        if let Some(driver) = self.feedback.as_mut()
            && let Ok(shown) = self.display.try_lock()
            && let Some(why) = driver.update(shown.feedback)
        {
            say_line(&format!("gamepad: force feedback stopped ({why})"));
        }
        match self.active {
            Some(id) => Poll::Input(control::gamepad::read(
                &crate::gilrs_pad::Pad(self.gilrs.gamepad(id)),
                &self.mapping,
                self.mode,
            )),
            None => Poll::Nothing,
        }
    }
}

/// What the task's trips came to, shared with the run's summary.
pub type TaskReport = std::sync::Arc<std::sync::Mutex<TaskTrips>>;

/// The trips judged so far, and the brick error within which one counts as placed (m).
#[derive(Clone, Debug, Default)]
pub struct TaskTrips {
    pub trips: Vec<Trip>,
    pub tolerance_m: f64,
}

/// The task's scripted operator (a scenario, once, or the station's default task, trip after
/// trip), watching what the display shows; marks its progress in the recording, names the
/// step on the HUD and reports each trip; finishes when every wanted trip is done.
#[derive(Debug)]
pub struct TaskSource {
    task: TaskLoop,
    display: Display,
    record: RecordSender,
    hud: StatusSlot,
    report: TaskReport,
    /// The brick error (m) within which a trip counts as placed.
    tolerance_m: f64,
    step: Option<&'static str>,
    /// The operator's cycles recorded so far, and the trips reported.
    cycles_recorded: usize,
    trips_reported: usize,
}

impl TaskSource {
    pub fn new(
        task: TaskLoop,
        tolerance_m: f64,
        (display, hud, report): (Display, StatusSlot, TaskReport),
    ) -> Self {
        if let Ok(mut r) = report.lock() {
            r.tolerance_m = tolerance_m;
        }
        Self {
            task,
            display,
            record: RecordSender::disabled(),
            hud,
            report,
            tolerance_m,
            step: None,
            cycles_recorded: 0,
            trips_reported: 0,
        }
    }

    /// Each of the operator's cycles once it has ended (its wait known).
    fn record_cycles(&mut self, t_us: u64) {
        let cycles = self.task.cycles();
        while let Some(c) = cycles.get(self.cycles_recorded)
            && !c.wait_s.is_nan()
        {
            self.record.send(Record::Cycle {
                t_us,
                cycle: c.clone(),
            });
            self.cycles_recorded += 1;
        }
    }

    /// Each trip once judged: said in a line, into the summary's report.
    fn report_trips(&mut self) {
        let trips = self.task.trips();
        for trip in trips.get(self.trips_reported..).unwrap_or_default() {
            say_line(&format!("task: {}", trip_words(trip)));
            if let Ok(mut r) = self.report.lock() {
                r.trips.push(trip.clone());
            }
        }
        self.trips_reported = trips.len();
    }

    /// The HUD's task lines: the trip and step under way, and how the last trip ended.
    fn show(&self) {
        let doing = self.task.doing().map_or_else(
            || "ended".to_owned(),
            |(n, step)| {
                format!(
                    "trip {n} ({}): {step}",
                    if n % 2 == 1 { "there" } else { "back" }
                )
            },
        );
        let mut lines = vec![Line {
            label: "task",
            value: doing,
            level: LineLevel::Ok,
        }];
        if let Some(t) = self.task.trips().last() {
            let placed = t.brick_error_m.is_some_and(|e| e <= self.tolerance_m);
            lines.push(Line {
                label: "last trip",
                value: trip_words(t),
                level: match (t.abandoned_at, placed) {
                    (Some(_), _) => LineLevel::Alarm,
                    (None, true) => LineLevel::Ok,
                    (None, false) => LineLevel::Notice,
                },
            });
        }
        if let Ok(mut hud) = self.hud.lock() {
            hud.task = lines;
        }
    }

    fn mark(&self, t_us: u64, marker: Marker, name: &'static str) {
        self.record.send(Record::Marker { t_us, marker, name });
    }
}

/// A trip in words: where the brick ended and how long it took, or where it was given up.
fn trip_words(t: &Trip) -> String {
    match (t.abandoned_at, t.brick_error_m, t.task_time_s) {
        (Some(step), _, _) => format!("trip {} given up at {step}", t.number),
        (None, Some(e), Some(s)) => format!(
            "trip {} placed {:.0} mm from its spot in {s:.1} s",
            t.number,
            e * 1e3
        ),
        (None, None, Some(s)) => format!("trip {} done in {s:.1} s", t.number),
        (None, _, None) => format!("trip {}", t.number),
    }
}

impl InputSource for TaskSource {
    fn attach_recorder(&mut self, record: RecordSender) {
        self.record = record;
    }

    fn poll(&mut self, now_us: u64, t_s: f64) -> Poll {
        let shown = self.display.lock().map(|d| *d).unwrap_or_default();
        let world = SeenWorld {
            bricks: shown.bricks(),
            registered: shown.world_registered,
        };
        let act = self
            .task
            .act(t_s, shown.robot.as_ref(), &world, shown.lag_s);
        self.record_cycles(now_us);
        self.report_trips();
        if self.task.step_name() != self.step {
            self.step = self.task.step_name();
            if let Some(name) = self.step {
                self.mark(now_us, Marker::Step, name);
            }
            self.show();
        }
        match act {
            Act::Input(i) => Poll::Input(i),
            Act::Instant(name, i) => {
                self.mark(now_us, Marker::Instant, name);
                Poll::Input(i)
            }
            Act::Abandoned(name) => {
                say_line(&format!(
                    "task: step {name} went wrong; the machine holds (the deadman held, the sticks at rest)"
                ));
                self.mark(now_us, Marker::Abandoned, name);
                self.show();
                Poll::Input(OperatorInput::hold())
            }
            Act::Done => {
                self.mark(now_us, Marker::Done, "");
                self.show();
                Poll::Finished
            }
        }
    }
}

/// A scripted operator (demo, script, scenario) that re-presses the deadman when the display
/// asks for it (`control::operator::Rearm`). Human inputs (a gamepad, the Foxglove panels) are
/// never wrapped: their operator re-presses.
#[derive(Debug)]
pub struct Rearming<S> {
    inner: S,
    display: Display,
    rearm: Rearm,
}

impl<S: InputSource> Rearming<S> {
    pub fn new(inner: S, display: Display) -> Self {
        Self {
            inner,
            display,
            rearm: Rearm::default(),
        }
    }
}

impl<S: InputSource> InputSource for Rearming<S> {
    fn attach_recorder(&mut self, record: RecordSender) {
        self.inner.attach_recorder(record);
    }

    fn poll(&mut self, now_us: u64, t_s: f64) -> Poll {
        let asked = self
            .display
            .lock()
            .is_ok_and(|d| d.safety_reasons.intersects(control::safety::Reasons::REARM));
        self.rearm.note(now_us, asked);
        match self.inner.poll(now_us, t_s) {
            Poll::Input(i) => Poll::Input(self.rearm.filter(now_us, i)),
            other => other,
        }
    }
}

/// Polls `source` until the daemon quits or the source finishes; sets `finished` then.
pub fn input_loop(
    mut source: Box<dyn InputSource>,
    inputs: &InputQueue,
    quit: &AtomicBool,
    finished: &AtomicBool,
) {
    let clock = inputs.clock();
    let start = clock.now_us();
    while !quit.load(Ordering::SeqCst) {
        let now = clock.now_us();
        match source.poll(now, (now - start) as f64 * 1e-6) {
            Poll::Input(i) => {
                let _ = inputs.send_at(now, i);
            }
            Poll::Nothing => {}
            Poll::Finished => {
                finished.store(true, Ordering::SeqCst);
                return;
            }
        }
        std::thread::sleep(POLL_PERIOD);
    }
}
