//! The `vcr-link` thread: the transport to the robot, opened from the configuration. Sends
//! what the control thread queued (and a heartbeat when nothing else went out), hands
//! telemetry back, records both as frames, and never stops on a send or receive error.

use std::io::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use control::records::{RawFrame, Record, RecordSender};
use control::stats::Samples;
use transport::{LinkAddress, SlcanRole};
use wire::protocol::{Message, Telemetry};
use wire::{Clock as _, MonotonicClock, Transport};

use crate::config::{Config, TransportKind};

/// A message the control thread queued for the robot.
#[derive(Debug)]
pub struct Queued {
    pub message: Message,
    /// When the operator input this command carries was made (for input-to-wire latency).
    pub input_us: Option<u64>,
}

pub fn open_link(c: &Config, clock: MonotonicClock) -> anyhow::Result<Box<dyn Transport>> {
    let l = &c.link;
    let address = match l.transport {
        TransportKind::Sim => {
            anyhow::bail!("the simulated robot's link is opened as the simulator starts")
        }
        TransportKind::Serial => LinkAddress::Serial {
            path: l.device.clone(),
            baud: l.baud,
        },
        TransportKind::Slcan => LinkAddress::Slcan {
            path: l.device.clone(),
            baud: l.baud,
            role: SlcanRole::Host {
                bitrate_code: l.slcan_bitrate_code,
            },
            node: l.node,
        },
        TransportKind::Udp => LinkAddress::Udp {
            bind: l.local_udp.clone(),
            peer: Some(
                l.device
                    .parse()
                    .with_context(|| format!("link.device `{}` is not an address", l.device))?,
            ),
        },
        TransportKind::Can => LinkAddress::Can {
            iface: l.device.clone(),
            node: l.node,
        },
    };
    Ok(transport::open(&address, clock)?)
}

pub fn link_loop(
    mut transport: Box<dyn Transport>,
    clock: MonotonicClock,
    commands: Receiver<Queued>,
    telemetry: SyncSender<(u64, Telemetry)>,
    wire: Arc<Mutex<Samples>>,
    count: Arc<AtomicU64>,
    record: &RecordSender,
) -> (u64, wire::LinkStats) {
    let mut sent = 0;
    let mut next_stats_us = clock.now_us() + 1_000_000;
    let mut reported = false;
    let mut last_send_us: Option<u64> = None;
    let mut heartbeat_seq = 0u32;
    loop {
        // Runs until the control thread has finished (its hold commands included) and hung up.
        let mut quitting = false;
        // A heartbeat when nothing else went out for 100 ms (the protocol's rule): it also tells
        // a UDP robot where to send its telemetry.
        let now = clock.now_us();
        if last_send_us.is_none_or(|t| now.saturating_sub(t) >= 100_000) {
            heartbeat_seq = heartbeat_seq.wrapping_add(1);
            let hb = Message::Heartbeat(wire::protocol::Heartbeat {
                seq: heartbeat_seq,
                time_us: now,
            });
            if transport.send(&hb).is_ok() {
                last_send_us = Some(now);
            }
        }
        loop {
            let q = match commands.try_recv() {
                Ok(q) => q,
                Err(std::sync::mpsc::TryRecvError::Empty) => break,
                Err(std::sync::mpsc::TryRecvError::Disconnected) => {
                    quitting = true;
                    break;
                }
            };
            match transport.send(&q.message) {
                Ok(()) => {
                    sent += 1;
                    last_send_us = Some(clock.now_us());
                    if let Message::Command(command) = q.message
                        && record.is_enabled()
                    {
                        record.send(Record::Command {
                            t_us: clock.now_us(),
                            command,
                            frame: RawFrame::of(&q.message),
                        });
                    }
                    if let (Some(t), Ok(mut w)) = (q.input_us, wire.try_lock()) {
                        w.push((clock.now_us().saturating_sub(t)) as f64);
                    }
                }
                Err(e) if !reported => {
                    // Reported once; the control loop's link watchdog stops the machine.
                    let _ = writeln!(std::io::stderr().lock(), "error: link: {e}");
                    reported = true;
                }
                Err(_) => {}
            }
        }
        if quitting {
            let stats = transport.stats();
            record.send(Record::Link {
                t_us: clock.now_us(),
                stats,
            });
            return (sent, stats);
        }
        if clock.now_us() >= next_stats_us {
            next_stats_us += 1_000_000;
            record.send(Record::Link {
                t_us: clock.now_us(),
                stats: transport.stats(),
            });
        }
        match transport.recv(Duration::from_millis(1)) {
            Ok(Some(m @ Message::Telemetry(t))) => {
                count.fetch_add(1, Ordering::Relaxed);
                let now = clock.now_us();
                let _ = telemetry.try_send((now, t));
                if record.is_enabled() {
                    record.send(Record::Telemetry {
                        t_us: now,
                        telemetry: t,
                        frame: RawFrame::of(&m),
                    });
                }
            }
            Ok(_) => {}
            Err(e) => {
                if !reported {
                    let _ = writeln!(std::io::stderr().lock(), "error: link: {e}");
                    reported = true;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
        }
    }
}
