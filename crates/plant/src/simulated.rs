//! The simulated machine as a configuration, a scenario and the `robot-sim` command line all
//! state it: how its parameters stray from the nominal model, the link impairments it sees in
//! each direction, and the seed of both. One type for all three.

use serde::{Deserialize, Serialize};
use wire::Impairment;

/// The structure of the simulated machine.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PlantKind {
    /// The nominal model's own structure, its parameters off by `mismatch`.
    #[default]
    Nominal,
    /// [`crate::DetailedMachine`]: a shared pump, second-order spools, compliance, friction,
    /// relief valves and a payload-dependent swing, beyond the mismatch.
    Detailed,
}

impl PlantKind {
    pub fn name(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::Detailed => "detailed",
        }
    }
}

impl core::str::FromStr for PlantKind {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "nominal" => Ok(Self::Nominal),
            "detailed" => Ok(Self::Detailed),
            other => Err(format!("unknown plant `{other}`: nominal or detailed")),
        }
    }
}

/// A simulated machine behind an emulated link.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulatedMachine {
    /// One-way delay, each direction.
    pub delay_ms: f64,
    /// ± jitter around the delay.
    pub jitter_ms: f64,
    /// Probability that a message is lost, each direction.
    pub loss: f64,
    /// Losses in bursts of this mean length (Gilbert–Elliott, `loss` the long-run share); 0:
    /// independent losses.
    pub loss_burst_ms: f64,
    /// Probability that a message is delivered twice.
    pub duplicate: f64,
    /// Probability that a message may overtake earlier ones.
    pub reorder: f64,
    /// Probability per message that a delay burst (a radio fade) of `burst_ms` starts.
    pub burst_probability: f64,
    pub burst_ms: f64,
    /// How far the machine's parameters stray from the model (fraction).
    pub mismatch: f64,
    /// Which machine stands behind the link: the nominal model's structure, or the detailed one.
    pub plant: PlantKind,
    /// Seeds the link emulation and the mismatch.
    pub seed: u64,
    /// The simulated controller powers off after this long (0: never): to rehearse losing
    /// the machine.
    pub power_off_after_s: f64,
    /// The whole chain of a real machine: the onboard controller drives the machine's valve
    /// drives and encoders as CANopen nodes over a bus (in memory), the plant behind them.
    /// False: the controller drives the plant in process.
    pub bus: bool,
    /// The radio between the machine and the network (`[sim.radio.from_machine]`, the
    /// machine's uplink, and `[sim.radio.to_machine]`): a rate, the queue in front of it and
    /// the rate's changes, shared by every flow of its direction. Unset: no limit.
    pub radio: wire::radio::RadioLinkConfig,
}

/// The built-in simulated robot of `vcrd run --sim`: a slow radio link of 250 ms each way.
impl Default for SimulatedMachine {
    fn default() -> Self {
        Self {
            delay_ms: 250.0,
            jitter_ms: 20.0,
            loss: 0.02,
            loss_burst_ms: 0.0,
            duplicate: 0.0,
            reorder: 0.0,
            burst_probability: 0.0,
            burst_ms: 0.0,
            mismatch: 0.1,
            plant: PlantKind::Nominal,
            seed: 1,
            power_off_after_s: 0.0,
            bus: false,
            radio: wire::radio::RadioLinkConfig::default(),
        }
    }
}

impl SimulatedMachine {
    /// The link's impairment, the same each way.
    pub fn impairment(&self) -> Impairment {
        Impairment {
            delay_ms: self.delay_ms,
            jitter_ms: self.jitter_ms,
            loss: self.loss,
            loss_burst_ms: self.loss_burst_ms,
            duplicate: self.duplicate,
            reorder: self.reorder,
            burst_probability: self.burst_probability,
            burst_ms: self.burst_ms,
        }
    }

    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        self.impairment().validate()?;
        if !(self.mismatch.is_finite() && (0.0..=0.9).contains(&self.mismatch)) {
            return Err(format!("mismatch = {} is outside [0, 0.9]", self.mismatch));
        }
        if !(self.power_off_after_s.is_finite() && self.power_off_after_s >= 0.0) {
            return Err(format!(
                "power_off_after_s = {} must be 0 (never) or positive",
                self.power_off_after_s
            ));
        }
        self.radio.validate().map_err(|e| format!("radio.{e}"))
    }
}
