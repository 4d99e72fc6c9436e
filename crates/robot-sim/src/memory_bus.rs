//! A CAN bus in memory between two ends in one process: what one sends, the other receives,
//! in order. The simulator's chain puts the onboard controller on one end and the machine's
//! nodes on the other. A full queue (a stalled end) refuses the frame, as a bus-off adapter's
//! write would fail: counted by the sender, never blocking it.

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::time::Duration;

use wire::can::CanFrame;
use wire::{CanBus, LinkError, LinkStats};

/// Frames one end may have in flight to the other.
const IN_FLIGHT: usize = 4096;

/// One end of the bus.
#[derive(Debug)]
pub struct MemoryBus {
    name: &'static str,
    tx: SyncSender<CanFrame>,
    rx: Receiver<CanFrame>,
    stats: LinkStats,
}

/// The two ends.
pub fn memory_bus() -> (MemoryBus, MemoryBus) {
    let (a_tx, b_rx) = sync_channel(IN_FLIGHT);
    let (b_tx, a_rx) = sync_channel(IN_FLIGHT);
    let end = |name, tx, rx| MemoryBus {
        name,
        tx,
        rx,
        stats: LinkStats::default(),
    };
    (
        end("bus master end", a_tx, a_rx),
        end("bus nodes end", b_tx, b_rx),
    )
}

impl MemoryBus {
    fn error(&self, why: &str) -> LinkError {
        LinkError::Io {
            device: self.name.into(),
            source: std::io::Error::other(why.to_owned()),
        }
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, f: &CanFrame) -> Result<(), LinkError> {
        match self.tx.try_send(*f) {
            Ok(()) => {
                self.stats.sent += 1;
                Ok(())
            }
            Err(TrySendError::Full(_)) => {
                self.stats.write_errors += 1;
                Err(self.error("the other end takes nothing (queue full)"))
            }
            Err(TrySendError::Disconnected(_)) => Err(self.error("the other end is gone")),
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, LinkError> {
        let got = if timeout.is_zero() {
            self.rx.try_recv().map_err(|e| match e {
                std::sync::mpsc::TryRecvError::Empty => RecvTimeoutError::Timeout,
                std::sync::mpsc::TryRecvError::Disconnected => RecvTimeoutError::Disconnected,
            })
        } else {
            self.rx.recv_timeout(timeout)
        };
        match got {
            Ok(f) => {
                self.stats.received += 1;
                Ok(Some(f))
            }
            Err(RecvTimeoutError::Timeout) => Ok(None),
            Err(RecvTimeoutError::Disconnected) => Err(self.error("the other end is gone")),
        }
    }

    fn stats(&self) -> LinkStats {
        self.stats
    }
}
