//! The simulated machine's end of the link, on the clock its site's other flows read.

use wire::{Conditioned, MonotonicClock, Transport};

use crate::site::{SimError, SimOptions};

/// The machine's end of the link as the simulated machine sees it.
pub(crate) type MachineLink = Conditioned<Box<dyn Transport>, MonotonicClock>;

/// The machine's end of the link: its transport seen through the emulated slow link and,
/// where one is modelled, the radio its other flows share; and the clock they all read.
pub(crate) fn machine_link(a: &SimOptions) -> Result<(MachineLink, MonotonicClock), SimError> {
    let radio = match &a.radio {
        Some(r) => r.clone(),
        None => wire::radio::RadioLink::new(&a.machine.radio, MonotonicClock::new())
            .map_err(|e| SimError::RunningMachine(format!("[sim] radio.{e}")))?,
    };
    let clock = radio.clock;
    let impairment = a.machine.impairment();
    let key = a.key.as_ref().map(|k| (k, wire::auth::Direction::Downlink));
    let inner = transport::open(&a.link, clock, key)?;
    let link = Conditioned::new(inner, clock, impairment, impairment, a.machine.seed)
        .through(radio.from_machine, radio.to_machine);
    Ok((link, clock))
}
