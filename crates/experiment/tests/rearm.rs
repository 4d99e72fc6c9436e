//! The station's control core driving the onboard controller through its CANopen bus, in
//! lockstep over a link of 100 ms each way: a drive lost for 2 s while the machine moves
//! leaves the machine held once the drive is back (`REARM_NEEDED`); the station's display asks
//! for a re-press, the scripted operator gives it, the release reaches the machine as a
//! command that is not enabled, and the machine moves again.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::VecDeque;

use collision::Scene;
use control::ControlCore;
use control::operator::{OperatorInput, Rearm};
use control::safety::{Reasons, SafetyConfig};
use kinematics::Robot;
use onboard::bus_plan::BusPlan;
use plant::Params;
use robot_sim::SimRobot;
use robot_sim::bus_machine::BusChain;
use wire::protocol::{Command, Message, Telemetry, status_flags};

const ONE_WAY_US: u64 = 100_000;

#[test]
fn a_drive_lost_while_moving_is_rearmed_through_the_station_and_the_machine_moves_again() {
    let robot = Robot::builtin().unwrap();
    let plan = BusPlan::new(&robot.description().bus).unwrap();
    let sim = SimRobot::new(robot.clone(), Params::nominal(&robot), 200_000);
    let start = *sim.state();
    let mut chain = BusChain::new(sim, &plan).unwrap();
    assert!(chain.run_until_true(3_000_000, |c| c.master.running()));
    let scene = Scene::generated(&robot).unwrap();
    let mut core = ControlCore::new(robot, scene, SafetyConfig::default(), ONE_WAY_US, start);
    let arm_valve = plan.bus.valve_nodes[1];
    let mut rearm = Rearm::default();
    let mut up: VecDeque<(u64, Telemetry)> = VecDeque::new();
    let mut down: VecDeque<(u64, Command)> = VecDeque::new();
    let (mut held, mut asked) = (false, false);
    let t0 = chain.now_us;
    let swing = |c: &BusChain| c.machine.machine.state.swing_rad;
    let mut swing_at_restore = 0.0;
    while chain.now_us < t0 + 8_000_000 {
        let t = chain.now_us;
        let since = t - t0;
        if since == 1_000_000 {
            chain.machine.node_mut(arm_valve).unwrap().cut = true;
        }
        if since == 3_000_000 {
            chain.machine.node_mut(arm_valve).unwrap().cut = false;
            chain.power_on(arm_valve);
        }
        if since == 4_500_000 {
            swing_at_restore = swing(&chain);
        }
        if t.is_multiple_of(10_000) {
            let tel = chain.telemetry();
            held |= tel.status & status_flags::REARM_NEEDED != 0;
            up.push_back((t + ONE_WAY_US, tel));
        }
        while up.front().is_some_and(|(due, _)| *due <= t) {
            let (_, tel) = up.pop_front().unwrap();
            core.on_telemetry(t, &tel);
        }
        if t.is_multiple_of(2000) {
            let moving = OperatorInput {
                rates: [0.1, 0.0, 0.0, 0.0, 0.0],
                deadman: since >= 100_000,
                ..OperatorInput::default()
            };
            core.on_input(t, rearm.filter(t, moving));
            let out = core.tick(t);
            let asking = out.decision.reasons.contains(Reasons::REARM);
            asked |= asking && since > 3_000_000;
            rearm.note(t, asking && since > 200_000);
            if let Some(c) = out.command {
                down.push_back((t + ONE_WAY_US, c));
            }
        }
        while down.front().is_some_and(|(due, _)| *due <= t) {
            let (_, c) = down.pop_front().unwrap();
            chain.on_message(Message::Command(c));
        }
        chain.step();
    }
    assert!(
        held,
        "the machine held for a re-arm after its drive came back"
    );
    assert!(asked, "the display asked for a re-press");
    let tel = chain.telemetry();
    assert_eq!(
        tel.status & status_flags::REARM_NEEDED,
        0,
        "{:#x}",
        tel.status
    );
    let moved = swing(&chain) - swing_at_restore;
    assert!(moved > 0.1, "the swing moved {moved} rad after the re-arm");
}
