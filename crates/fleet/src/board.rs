//! The operations centre's board: the fleet as successive surveys see it, where a machine that
//! drops out of a survey stays on the board as gone, with what it last announced, instead of
//! vanishing from under the operator's eyes; and the tone each machine's state is shown in.

use std::collections::BTreeMap;

use crate::announce::{FleetEntry, MachineState};
use crate::name::MachineName;

/// How a machine's row is drawn: what it asks of the person watching.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tone {
    /// Moving under its holder.
    Moving,
    /// Running and holding still: free to take, or held at rest.
    Ready,
    /// An e-stop, a fault, or its holder's commands stopped (its watchdog): someone must look.
    Alarm,
    /// Gone, silent or still starting: nothing is known of it now.
    Absent,
}

impl Tone {
    pub fn of(r: &FleetEntry) -> Self {
        match (r.alive, &r.announcement) {
            (false, _) | (true, None) => Self::Absent,
            (true, Some(a)) if a.is_free() => Self::Ready,
            (true, Some(a)) => match a.state {
                MachineState::Enabled => Self::Moving,
                MachineState::Holding => Self::Ready,
                MachineState::EStop | MachineState::Fault | MachineState::Watchdog => Self::Alarm,
                MachineState::Starting => Self::Absent,
            },
        }
    }
}

/// One machine as the board shows it.
#[derive(Clone, Debug, PartialEq)]
pub struct BoardRow {
    pub cells: [String; 6],
    pub tone: Tone,
}

/// Every machine seen since the board started, and when it was last in a survey.
#[derive(Clone, Debug, Default)]
pub struct FleetBoard {
    machines: BTreeMap<MachineName, (FleetEntry, f64)>,
}

impl FleetBoard {
    /// Takes a survey made at `now_s` (any clock the caller keeps): each machine in it as it
    /// stands; each seen before and missing from it as gone, its last announcement kept.
    pub fn update(&mut self, survey: Vec<FleetEntry>, now_s: f64) {
        for (entry, _) in self.machines.values_mut() {
            entry.alive = false;
            entry.round_trip_ms = None;
        }
        for entry in survey {
            self.machines.insert(entry.machine.clone(), (entry, now_s));
        }
    }

    /// The rows at `now_s`, by machine name; a machine gone says when it was last seen
    /// instead of its telemetry's age then.
    pub fn rows(&self, now_s: f64) -> Vec<BoardRow> {
        self.machines
            .values()
            .map(|(e, seen_s)| {
                let mut cells = crate::announce::cells(e);
                if !e.alive {
                    cells[5] = format!("last seen {:.0} s ago", (now_s - seen_s).max(0.0));
                }
                BoardRow {
                    cells,
                    tone: Tone::of(e),
                }
            })
            .collect()
    }

    /// The board in one line: each machine and its state (a log line when it changes).
    pub fn summary(&self) -> String {
        let words: Vec<String> = self
            .machines
            .values()
            .map(|(e, _)| format!("{} {}", e.machine, crate::announce::state_words(e)))
            .collect();
        format!("{} machines: {}", words.len(), words.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::announce::MachineAnnouncement;

    fn entry(name: &str, state: MachineState) -> FleetEntry {
        let machine = MachineName::new(name).unwrap();
        let mut a = MachineAnnouncement::starting(machine.clone(), "vcr-lab-1", "00");
        a.state = state;
        a.holder = Some(crate::StationName::new("centre-1").unwrap());
        FleetEntry {
            machine,
            alive: true,
            announcement: Some(a),
            round_trip_ms: Some(4.0),
        }
    }

    #[test]
    fn a_machine_missing_from_a_survey_stays_on_the_board_as_gone() {
        let mut board = FleetBoard::default();
        board.update(
            vec![
                entry("site-a/exc-3", MachineState::Enabled),
                entry("site-a/exc-4", MachineState::Holding),
            ],
            10.0,
        );
        let tones: Vec<Tone> = board.rows(10.0).iter().map(|r| r.tone).collect();
        assert_eq!(tones, [Tone::Moving, Tone::Ready]);
        assert_eq!(board.rows(10.0)[0].cells[4], "2 ms");
        board.update(vec![entry("site-a/exc-4", MachineState::EStop)], 11.0);
        let rows = board.rows(13.0);
        assert_eq!(rows.len(), 2, "{rows:?}");
        assert_eq!(rows[0].cells[2], "gone");
        assert_eq!(rows[0].cells[4], "-", "no delay for a machine gone");
        assert_eq!(rows[0].cells[5], "last seen 3 s ago");
        assert_eq!(rows[0].tone, Tone::Absent);
        assert_eq!(rows[1].tone, Tone::Alarm);
        assert_eq!(
            board.summary(),
            "2 machines: site-a/exc-3 gone, site-a/exc-4 e-stop"
        );
        // Back again: as it stands.
        board.update(vec![entry("site-a/exc-3", MachineState::Holding)], 14.0);
        assert_eq!(board.rows(14.0)[0].tone, Tone::Ready);
    }

    #[test]
    fn each_state_has_its_tone() {
        for (state, tone) in [
            (MachineState::Starting, Tone::Absent),
            (MachineState::Holding, Tone::Ready),
            (MachineState::Enabled, Tone::Moving),
            (MachineState::Watchdog, Tone::Alarm),
            (MachineState::EStop, Tone::Alarm),
            (MachineState::Fault, Tone::Alarm),
        ] {
            assert_eq!(Tone::of(&entry("site-a/exc-3", state)), tone, "{state:?}");
        }
        let mut silent = entry("site-a/exc-3", MachineState::Holding);
        silent.announcement = None;
        assert_eq!(Tone::of(&silent), Tone::Absent);
        // Nobody holds it: its watchdog holding it is its rest, not an alarm.
        let mut free = entry("site-a/exc-3", MachineState::Watchdog);
        if let Some(a) = free.announcement.as_mut() {
            a.holder = None;
        }
        assert_eq!(Tone::of(&free), Tone::Ready);
        assert_eq!(crate::announce::state_words(&free), "free");
    }
}
