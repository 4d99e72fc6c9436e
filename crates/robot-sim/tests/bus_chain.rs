//! The onboard controller driving the simulated machine through its CANopen bus, in lockstep:
//! boot to ACTIVE, the servo through the drives, and the machine-side safety (link loss to
//! HOLD, e-stop to DISABLED, a silent node stopping the machine, a wrong device refused).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use canopen::cia408::DriveState;
use kinematics::Robot;
use onboard::bus_plan::BusPlan;
use onboard::canopen_devices::BusEvent;
use plant::Params;
use robot_sim::SimRobot;
use robot_sim::bus_machine::BusChain;
use wire::protocol::{Command, EStop, Message, command_flags, fault_flags, status_flags};

const WATCHDOG_US: u64 = 200_000;

fn sim() -> SimRobot {
    let robot = Robot::builtin().unwrap();
    let params = Params::nominal(&robot);
    SimRobot::new(robot, params, WATCHDOG_US)
}

/// The built-in machine with inclinometers instead of the three cylinders' encoders, and its
/// bus.
fn with_inclinometers() -> (SimRobot, BusPlan) {
    let mut description = Robot::builtin().unwrap().description().clone();
    description.bus.joint_sensors = kinematics::JointSensors::Inclinometers;
    let robot = Robot::from_description(description).unwrap();
    let plan = BusPlan::new(&robot.description().bus).unwrap();
    let params = Params::nominal(&robot);
    (SimRobot::new(robot, params, WATCHDOG_US), plan)
}

fn plan() -> BusPlan {
    BusPlan::new(&Robot::builtin().unwrap().description().bus).unwrap()
}

/// A command holding the machine where it is, boom `boom_m` further out.
fn command(chain: &BusChain, seq: u32, boom_m: f32) -> Command {
    let st = chain.machine.machine.state;
    let mut c = Command {
        seq,
        flags: command_flags::ENABLE,
        swing_target_rad: st.swing_rad as f32,
        ..Command::default()
    };
    for (t, a) in c.cylinders.iter_mut().zip(st.axes) {
        t.stroke_m = a.stroke_m as f32;
    }
    c.cylinders[0].stroke_m += boom_m;
    c
}

fn drives(chain: &BusChain) -> Vec<DriveState> {
    chain.machine.nodes[..5]
        .iter()
        .map(|n| n.drive_state())
        .collect()
}

/// Every valve drive is in `state`.
fn all_drives(chain: &BusChain, state: DriveState) {
    let d = drives(chain);
    assert!(d.iter().all(|d| *d == state), "not all {state:?}: {d:?}");
}

fn booted(plan: &BusPlan) -> BusChain<'_> {
    let mut chain = BusChain::new(sim(), plan).unwrap();
    assert!(
        chain.run_until_true(3_000_000, |c| c.master.running()),
        "{:?}",
        chain.events
    );
    chain
}

#[test]
fn the_master_boots_every_node_and_the_servo_moves_the_boom_through_its_drive() {
    let plan = plan();
    let mut chain = booted(&plan);
    let boot_us = chain.events.iter().find_map(|e| match e {
        BusEvent::Operational { boot_us } => Some(*boot_us),
        _ => None,
    });
    assert!(boot_us.is_some_and(|t| t <= 500_000), "{:?}", chain.events);
    eprintln!(
        "boot to operational, ten nodes: {} ms",
        boot_us.unwrap_or(0) / 1000
    );
    assert!(
        drives(&chain)
            .iter()
            .all(|d| *d == DriveState::Hold || *d == DriveState::Disabled)
    );
    let start_m = chain.machine.machine.state.axes[0].stroke_m;
    let target = command(&chain, 1, -0.04);
    for seq in 0..150 {
        chain.on_message(Message::Command(Command { seq, ..target }));
        chain.run_until(chain.now_us + 10_000);
    }
    all_drives(&chain, DriveState::Active);
    let stroke = chain.machine.machine.state.axes[0].stroke_m;
    assert!(
        (stroke - f64::from(target.cylinders[0].stroke_m)).abs() < 0.002,
        "boom from {start_m} to {stroke}, target {}",
        target.cylinders[0].stroke_m
    );
    // Telemetry reads the encoders: within their noise (0.05 mm, uniform) of the plant.
    let tel = chain.telemetry();
    assert!((f64::from(tel.cylinders[0].stroke_m) - stroke).abs() < 2e-4);
    assert_eq!(tel.faults & fault_flags::NODE, 0);
}

#[test]
fn link_loss_puts_every_drive_in_hold_with_closed_spools_within_100_ms_of_the_watchdog() {
    let plan = plan();
    let mut chain = booted(&plan);
    let mut worst_us = 0;
    let mut seq = 0;
    for k in 0..1000u64 {
        // Commands for a while (a varying phase against the SYNC), moving the boom a little.
        let until = chain.now_us + 40_000 + (k * 7_919) % 60_000;
        let sign = if k % 2 == 0 { -1.0 } else { 1.0 };
        let c = command(&chain, seq, sign * 0.002);
        while chain.now_us < until {
            seq += 1;
            chain.on_message(Message::Command(Command { seq, ..c }));
            chain.run_until(chain.now_us + 5_000);
        }
        assert!(
            drives(&chain).iter().all(|d| *d == DriveState::Active),
            "dropout {k}"
        );
        // The last command came one 5 ms step ago.
        let last_us = chain.now_us - 5_000;
        let held = chain.run_until_true(WATCHDOG_US + 500_000, |c| {
            c.machine.nodes[..5]
                .iter()
                .all(|n| n.drive_state() == DriveState::Hold && n.spool() == 0.0)
        });
        assert!(held, "dropout {k}: {:?}", drives(&chain));
        worst_us = worst_us.max(chain.now_us.saturating_sub(last_us + WATCHDOG_US));
    }
    eprintln!(
        "worst of 1000 dropouts: HOLD {} ms after the watchdog time",
        worst_us / 1000
    );
    assert!(worst_us <= 100_000, "{worst_us} µs");
    assert_eq!(chain.controller.counts.watchdog_trips, 1000);
}

#[test]
fn an_estop_disables_every_drive_and_they_stay_disabled_until_reset() {
    let plan = plan();
    let mut chain = booted(&plan);
    let c = command(&chain, 1, 0.0);
    chain.on_message(Message::Command(c));
    chain.run_until(chain.now_us + 30_000);
    assert!(drives(&chain).iter().all(|d| *d == DriveState::Active));
    assert!(chain.enable.enabled);
    chain.on_message(Message::EStop(EStop::default()));
    let t0 = chain.now_us;
    assert!(chain.run_until_true(100_000, |c| {
        drives(c).iter().all(|d| *d == DriveState::Disabled)
    }));
    eprintln!("e-stop to DISABLED: {} ms", (chain.now_us - t0) / 1000);
    assert!(
        !chain.enable.enabled,
        "the enable output stays up after an e-stop"
    );
    for seq in 2..20 {
        chain.on_message(Message::Command(Command { seq, ..c }));
        chain.run_until(chain.now_us + 10_000);
    }
    assert!(drives(&chain).iter().all(|d| *d == DriveState::Disabled));
    assert!(!chain.enable.enabled);
}

#[test]
fn a_silent_node_is_named_within_one_and_a_half_periods_and_the_machine_holds() {
    let plan = plan();
    let mut chain = booted(&plan);
    let c = command(&chain, 1, 0.0);
    chain.on_message(Message::Command(c));
    chain.run_until(chain.now_us + 30_000);
    let arm_encoder = plan.bus.stroke_encoder_nodes[1];
    chain.machine.node_mut(arm_encoder).unwrap().cut = true;
    let t0 = chain.now_us;
    let heard = chain.run_until_true(1_000_000, |c| {
        c.events
            .iter()
            .any(|e| matches!(e, BusEvent::Silent { node, .. } if *node == arm_encoder))
    });
    assert!(heard, "{:?}", chain.events);
    let heartbeat_us = u64::from(plan.bus.heartbeat_ms) * 1000;
    assert!(
        chain.now_us - t0 <= heartbeat_us * 3 / 2 + 2_000,
        "{} µs",
        chain.now_us - t0
    );
    let said = chain
        .events
        .iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>();
    assert!(said.iter().any(|s| s.contains("arm encoder")), "{said:?}");
    // Commands keep coming, but the machine holds and says why.
    for seq in 2..12 {
        chain.on_message(Message::Command(Command { seq, ..c }));
        chain.run_until(chain.now_us + 10_000);
    }
    all_drives(&chain, DriveState::Hold);
    assert!(chain.telemetry().faults & fault_flags::NODE != 0);
}

#[test]
fn an_encoder_where_a_valve_drive_belongs_is_refused_at_boot() {
    let mut bus = Robot::builtin().unwrap().description().bus;
    // The plan expects a valve drive at the first encoder's id, and an encoder there answers.
    bus.valve_nodes[0] = bus.stroke_encoder_nodes[0];
    bus.stroke_encoder_nodes[0] = 0x30;
    let plan = BusPlan::new(&bus).unwrap();
    let mut chain = BusChain::new(sim(), &plan).unwrap();
    chain.run_until(3_000_000);
    assert!(!chain.master.running());
    let said = chain
        .events
        .iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>();
    assert!(
        said.iter()
            .any(|s| s.contains("node 32") && s.contains("(profile 406), not profile 408")),
        "{said:?}"
    );
}

#[test]
fn no_valve_opens_on_values_the_sensors_have_not_yet_sent() {
    let plan = plan();
    let mut chain = BusChain::new(sim(), &plan).unwrap();
    // The operator holds the machine where it is, enabled, from before the bus is up.
    let hold = command(&chain, 1, 0.0);
    let mut widest: f64 = 0.0;
    let mut seq = 1;
    let mut running_at = None;
    while running_at.is_none_or(|t| chain.now_us < t + 200_000) {
        seq += 1;
        chain.on_message(Message::Command(Command { seq, ..hold }));
        for _ in 0..10 {
            chain.step();
            let open = chain.machine.nodes[..5].iter().map(|n| n.spool().abs());
            widest = open.fold(widest, f64::max);
        }
        if running_at.is_none() && chain.master.running() {
            running_at = Some(chain.now_us);
        }
        assert!(chain.now_us < 5_000_000, "{:?}", chain.events);
    }
    assert!(drives(&chain).iter().all(|d| *d == DriveState::Active));
    assert!(
        widest < 0.05,
        "a valve opened {:.0} % on a hold",
        widest * 100.0
    );
}

#[test]
fn telemetry_through_the_bus_is_the_plant_within_each_sensors_step() {
    let plan = plan();
    let mut chain = booted(&plan);
    chain.machine.noise = 0.0;
    let hold = command(&chain, 1, 0.0);
    for seq in 2..40 {
        chain.on_message(Message::Command(Command { seq, ..hold }));
        chain.run_until(chain.now_us + 10_000);
    }
    let tel = chain.telemetry();
    let st = chain.machine.machine.state;
    let b = plan.bus;
    for (k, (t, a)) in tel.cylinders.iter().zip(st.axes).enumerate() {
        assert!(
            (f64::from(t.stroke_m) - a.stroke_m).abs() <= b.stroke_step_m,
            "cylinder {k}: {t:?} {a:?}"
        );
        assert!(
            (f64::from(t.speed_m_s) - a.speed_m_s).abs() <= b.stroke_speed_step_m_s + 1e-3,
            "cylinder {k}: {t:?} {a:?}"
        );
    }
    // The cylinders' port pressures, from the drives' transducers (TPDO2): within a count of
    // the plant's (and the description's pressure resolution, which the plant's sensors keep).
    let c = Robot::builtin().unwrap().description().controller;
    let within_pa = b.pressure_step_pa + c.pressure_resolution_pa;
    for (k, (t, a)) in tel.cylinders.iter().zip(st.axes).enumerate() {
        assert!(a.pressure_a_pa > 1e5, "cylinder {k}: {a:?}");
        for (got, truth) in [
            (t.pressure_a_pa, a.pressure_a_pa),
            (t.pressure_b_pa, a.pressure_b_pa),
        ] {
            assert!(
                (f64::from(got) - truth).abs() <= within_pa,
                "cylinder {k}: {got} Pa over the bus, {truth} Pa in the plant"
            );
        }
    }
    let step_rad = core::f64::consts::TAU / f64::from(b.swing_counts_per_rev);
    assert!(
        (f64::from(tel.swing_rad) - st.swing_rad).abs() <= step_rad,
        "{} {}",
        tel.swing_rad,
        st.swing_rad
    );
}

/// The onboard computer dies (no heartbeat, SYNC or RPDO from one instant) 1000 times, at
/// instants spread over the master's heartbeat and SYNC periods, the boom moving: every drive
/// goes to FAULT_HOLD with its spool centred on its own, within its consumer time (0x1016:1,
/// counted from the master's last heartbeat) plus one drive cycle, and says so in an EMCY
/// with CiA 301's heartbeat error. No drive faults while the master lives.
#[test]
fn a_dead_master_puts_every_drive_in_its_fault_state_within_the_consumer_time() {
    let plan = plan();
    let consumer_us = u64::from(plan.bus.master_consumer_ms) * 1000;
    let mut worst_us = 0;
    for k in 0..1000u64 {
        let mut chain = booted(&plan);
        let c = command(&chain, 1, if k % 2 == 0 { -0.01 } else { 0.01 });
        let until = chain.now_us + 30_000 + (k * 7_919) % 100_000;
        let mut seq = 1;
        while chain.now_us < until {
            seq += 1;
            chain.on_message(Message::Command(Command { seq, ..c }));
            chain.run_until(chain.now_us + 1_000);
        }
        assert!(
            drives(&chain).iter().all(|d| *d == DriveState::Active),
            "death {k}: {:?}",
            drives(&chain)
        );
        chain.master_dead = true;
        let died_us = chain.now_us;
        let faulted = chain.run_until_true(consumer_us + 50_000, |c| {
            c.machine.nodes[..5]
                .iter()
                .all(|n| n.drive_state() == DriveState::FaultHold && n.spool() == 0.0)
        });
        assert!(faulted, "death {k}: {:?}", drives(&chain));
        worst_us = worst_us.max(chain.now_us - died_us);
        for n in &plan.bus.nodes()[..5] {
            let said = chain.unheard.iter().any(|(_, f)| {
                canopen::emcy::Emergency::decode(f)
                    .ok()
                    .flatten()
                    .is_some_and(|e| e.node == *n && e.error_code == canopen::emcy::HEARTBEAT_ERROR)
            });
            assert!(said, "death {k}: node {n} sent no heartbeat EMCY");
        }
    }
    eprintln!(
        "worst of 1000 master deaths: every drive in FAULT_HOLD {} ms after (consumer time {} ms)",
        worst_us / 1000,
        consumer_us / 1000
    );
    assert!(
        worst_us <= consumer_us + robot_sim::STEP_US,
        "{worst_us} µs"
    );
}

/// A drive of the right profile but another product than the description names (its
/// identity, 0x1018:2) is refused at boot, both products named; the rest of the bus as usual.
#[test]
fn a_drive_of_another_product_is_refused_at_boot_by_its_identity() {
    let mut bus = Robot::builtin().unwrap().description().bus;
    bus.valve_identity.product_code = Some(0x0999);
    let plan = BusPlan::new(&bus).unwrap();
    let mut chain = BusChain::new(sim(), &plan).unwrap();
    chain.run_until(3_000_000);
    assert!(!chain.master.running());
    let said: Vec<String> = chain.events.iter().map(|e| e.to_string()).collect();
    for n in bus.valve_nodes {
        assert!(
            said.iter()
                .any(|s| s.contains(&format!("node {n} is product 0x00000408"))
                    && s.contains("not the 0x00000999")),
            "{said:?}"
        );
    }
    // The encoders' identities are as described: none of them is named.
    assert!(
        !said.iter().any(|s| s.contains("node 32 is product")),
        "{said:?}"
    );
}

/// Sends `c` every 10 ms for `ms`.
fn commanding(chain: &mut BusChain, seq: &mut u32, c: Command, ms: u64) {
    for _ in 0..ms / 10 {
        *seq += 1;
        chain.on_message(Message::Command(Command { seq: *seq, ..c }));
        chain.run_until(chain.now_us + 10_000);
    }
}

/// After a master death the drives stay in FAULT_HOLD through the new master's boot and any
/// enabled command; the operator's reset (the e-stop reset, deadman released) clears them with
/// CiA 408's fault-reset bit, and the deadman pressed again drives the machine.
#[test]
fn after_a_master_death_the_operators_reset_clears_the_drives_faults() {
    let plan = plan();
    let mut chain = booted(&plan);
    let mut seq = 0;
    let c = command(&chain, 0, 0.0);
    commanding(&mut chain, &mut seq, c, 100);
    assert!(drives(&chain).iter().all(|d| *d == DriveState::Active));
    chain.master_dead = true;
    chain.run_until(chain.now_us + 300_000);
    assert!(drives(&chain).iter().all(|d| *d == DriveState::FaultHold));
    chain.restart_master(&plan).unwrap();
    assert!(chain.run_until_true(3_000_000, |c| c.master.running()));
    let c = command(&chain, 0, 0.0);
    commanding(&mut chain, &mut seq, c, 200);
    all_drives(&chain, DriveState::FaultHold);
    let reset = Command {
        flags: command_flags::ESTOP_RESET,
        ..c
    };
    commanding(&mut chain, &mut seq, reset, 50);
    all_drives(&chain, DriveState::Hold);
    assert!(
        chain
            .events
            .iter()
            .any(|e| matches!(e, BusEvent::FaultReset { drives: 5 })),
        "{:?}",
        chain.events
    );
    commanding(&mut chain, &mut seq, c, 100);
    all_drives(&chain, DriveState::Active);
}

/// A drive powered off for 2 s and back while the machine moves: the master boots it again on
/// its own (identity, profile, configuration, start); the machine holds, the fault gone,
/// until the operator releases the deadman and presses it again. Back with another device's
/// identity it is refused and named, and the machine stays held.
#[test]
fn a_node_powered_off_and_back_is_booted_again_and_the_machine_rearmed() {
    let plan = plan();
    for other_device in [false, true] {
        let mut chain = booted(&plan);
        let mut seq = 0;
        let c = command(&chain, 0, 0.0);
        commanding(&mut chain, &mut seq, c, 100);
        let arm_valve = plan.bus.valve_nodes[1];
        chain.machine.node_mut(arm_valve).unwrap().cut = true;
        commanding(&mut chain, &mut seq, c, 2_000);
        assert!(
            drives(&chain)
                .iter()
                .enumerate()
                .all(|(k, d)| k == 1 || *d == DriveState::Hold)
        );
        let n = chain.machine.node_mut(arm_valve).unwrap();
        n.cut = false;
        chain.power_on(arm_valve);
        if other_device {
            chain
                .machine
                .node_mut(arm_valve)
                .unwrap()
                .set_product_code(0x0999);
        }
        commanding(&mut chain, &mut seq, c, 1_000);
        let said: Vec<String> = chain.events.iter().map(|e| e.to_string()).collect();
        assert!(
            said.iter()
                .any(|s| s.contains("node 17 (arm valve) booted again")),
            "{said:?}"
        );
        if other_device {
            assert!(
                said.iter()
                    .any(|s| s.contains("node 17 is product 0x00000999, not the 0x00000408")),
                "{said:?}"
            );
            assert!(drives(&chain).iter().all(|d| *d != DriveState::Active));
            assert!(chain.telemetry().faults & fault_flags::NODE != 0);
            continue;
        }
        let boot_us = chain.events.iter().find_map(|e| match e {
            BusEvent::Rebooted { node, boot_us, .. } if *node == arm_valve => Some(*boot_us),
            _ => None,
        });
        eprintln!(
            "the arm valve, powered on again: operational {} ms after its boot-up",
            boot_us.unwrap() / 1000
        );
        // The fault is gone, the deadman still held: the machine holds and says why.
        assert_eq!(chain.telemetry().faults & fault_flags::NODE, 0);
        all_drives(&chain, DriveState::Hold);
        let tel = chain.telemetry();
        assert!(
            tel.status & status_flags::REARM_NEEDED != 0,
            "{:#x}",
            tel.status
        );
        let released = Command { flags: 0, ..c };
        commanding(&mut chain, &mut seq, released, 50);
        commanding(&mut chain, &mut seq, c, 100);
        all_drives(&chain, DriveState::Active);
    }
}

/// One node babbles emergencies (5000 in a second) while the boom moves: the master passes on
/// ten a second and says the rest as one storm, naming the node; the machine goes on as
/// commanded, and the other nodes' emergencies still come through.
#[test]
fn an_emergency_storm_from_one_node_is_counted_and_named_and_moves_nothing() {
    let plan = plan();
    let mut chain = booted(&plan);
    let mut seq = 0;
    let c = command(&chain, 0, -0.02);
    commanding(&mut chain, &mut seq, c, 100);
    let wrist = plan.bus.valve_nodes[2];
    let babble = canopen::emcy::Emergency {
        node: wrist,
        error_code: 0x5000,
        register: 0x01,
        manufacturer: [0; 5],
    };
    let other = canopen::emcy::Emergency {
        node: plan.bus.stroke_encoder_nodes[0],
        ..babble
    };
    for k in 0..1000 {
        seq += 1;
        chain.on_message(Message::Command(Command { seq, ..c }));
        for _ in 0..5 {
            chain.master.on_frame(&babble.frame(), chain.now_us);
        }
        if k == 500 {
            chain.master.on_frame(&other.frame(), chain.now_us);
        }
        chain.step();
    }
    commanding(&mut chain, &mut seq, c, 1_100);
    let relayed = |node| {
        chain
            .events
            .iter()
            .filter(|e| matches!(e, BusEvent::Emergency { emcy, .. } if emcy.node == node))
            .count()
    };
    assert_eq!(relayed(wrist), 10, "{:?}", chain.events.len());
    assert_eq!(relayed(other.node), 1);
    let storm: Vec<String> = chain
        .events
        .iter()
        .filter(|e| matches!(e, BusEvent::EmergencyStorm { .. }))
        .map(|e| e.to_string())
        .collect();
    assert_eq!(
        storm,
        [
            "node 18 (wrist valve): an emergency storm, 4990 more emergencies in the last second withheld"
        ],
    );
    assert!(drives(&chain).iter().all(|d| *d == DriveState::Active));
}

/// A drive whose firmware has no heartbeat consumer (0x1016 absent) is refused at boot, the
/// object and the drive's answer named: the master does not drive a machine whose drives would
/// not stop on their own if it died.
#[test]
fn a_drive_that_refuses_the_masters_consumer_entry_is_refused_at_boot() {
    let plan = plan();
    let mut chain = BusChain::new(sim(), &plan).unwrap();
    let swing = plan.bus.swing_valve_node;
    chain.machine.node_mut(swing).unwrap().lacks(0x1016);
    chain.run_until(3_000_000);
    assert!(!chain.master.running());
    let said: Vec<String> = chain.events.iter().map(|e| e.to_string()).collect();
    assert!(
        said.iter()
            .any(|s| s.contains("node 20: writing 0x1016:1") && s.contains("does not exist")),
        "{said:?}"
    );
}

/// A retrofit machine: inclinometers on the boom, the arm and the gripper body and one on a
/// chassis tilted on the site, instead of the three cylinders' encoders. The master boots them
/// (CiA 410), turns their slopes into the strokes on the chain's own geometry with the tilt
/// taken out, and the servo moves the boom to its target through them.
#[test]
fn with_inclinometers_the_strokes_come_from_the_slopes_and_the_servo_closes_on_them() {
    let (sim, plan) = with_inclinometers();
    assert_eq!(plan.nodes.len(), 11);
    let mut chain = BusChain::new(sim, &plan).unwrap();
    chain.machine.tilt = kinematics::inclination::Tilt {
        pitch_rad: 0.05,
        roll_rad: -0.03,
    };
    assert!(
        chain.run_until_true(3_000_000, |c| c.master.running()),
        "{:?}",
        chain.events
    );
    let said: Vec<String> = chain.events.iter().map(|e| e.to_string()).collect();
    assert!(
        said.iter().all(|s| !s.contains("inclinometers:")),
        "{said:?}"
    );
    let mut seq = 0;
    let target = command(&chain, 0, -0.03);
    commanding(&mut chain, &mut seq, target, 1_500);
    all_drives(&chain, DriveState::Active);
    let tel = chain.telemetry();
    let st = chain.machine.machine.state;
    for (k, (t, a)) in tel.cylinders.iter().zip(st.axes).enumerate().take(3) {
        let err_m = (f64::from(t.stroke_m) - a.stroke_m).abs();
        eprintln!(
            "cylinder {k}: the stroke from the slopes {:.3} mm off the plant's",
            err_m * 1e3
        );
        assert!(
            err_m < 5e-4,
            "cylinder {k}: {t:?} against the plant's {a:?}"
        );
    }
    let boom_m = st.axes[0].stroke_m;
    let aim_m = f64::from(target.cylinders[0].stroke_m);
    assert!(
        (boom_m - aim_m).abs() < 0.002,
        "boom at {boom_m} m, aim {aim_m} m"
    );
}

/// An inclinometer that reads beyond ±90° (a sensor come loose, turned past the vertical): the
/// slope is refused and named once, the machine holds, and it moves again when the readings are
/// whole (after a re-arm: the fault held a moving machine).
#[test]
fn an_inclinometer_reading_beyond_ninety_degrees_is_named_and_moves_nothing() {
    let (sim, plan) = with_inclinometers();
    let mut chain = BusChain::new(sim, &plan).unwrap();
    assert!(chain.run_until_true(3_000_000, |c| c.master.running()));
    let mut seq = 0;
    let c = command(&chain, 0, -0.02);
    commanding(&mut chain, &mut seq, c, 200);
    all_drives(&chain, DriveState::Active);
    // 10 rad off: the sensor's 16-bit slope at its limit, 327.67°, whatever the pose.
    chain.machine.inclinometer_offset_rad[0] = 10.0;
    commanding(&mut chain, &mut seq, c, 300);
    all_drives(&chain, DriveState::Hold);
    let said: Vec<String> = chain
        .events
        .iter()
        .map(|e| e.to_string())
        .filter(|s| s.contains("inclinometers:"))
        .collect();
    assert_eq!(
        said,
        ["the inclinometers: the boom inclinometer reads 327.67°, beyond ±90°; the machine holds"]
    );
    chain.machine.inclinometer_offset_rad[0] = 0.0;
    commanding(&mut chain, &mut seq, c, 100);
    all_drives(&chain, DriveState::Hold);
    commanding(&mut chain, &mut seq, Command { flags: 0, ..c }, 50);
    commanding(&mut chain, &mut seq, c, 100);
    all_drives(&chain, DriveState::Active);
}
