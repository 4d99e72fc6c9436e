//! `vcrd eval-predictor`: the predictor against the simulated robot, condition by condition.

use crate::args::EvalArgs;

pub fn run(a: &EvalArgs) -> anyhow::Result<String> {
    let robot = crate::tools::load_robot(&a.robot)?;
    Ok(experiment::eval::run(&robot, &a.options())?)
}
