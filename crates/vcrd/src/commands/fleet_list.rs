//! `vcrd fleet`: the fleet as the configuration's Zenoh session reaches it — the machines
//! whose liveliness tokens are declared, each asked for its announcement — as a table or
//! as JSON lines.

use std::fmt::Write as _;
use std::time::Duration;

use anyhow::Context as _;
use fleet_zenoh::OpenSession as _;

pub fn run(a: &crate::args::FleetArgs) -> anyhow::Result<String> {
    let (config, _) = config::read(a.config.as_deref())?;
    let session = config
        .link
        .zenoh
        .open()
        .context("joining the fleet (`[link.zenoh]`)")?;
    let rows = fleet_zenoh::survey(&session, Duration::from_secs_f64(a.timeout_s))?;
    if !a.json {
        if rows.is_empty() {
            return Ok("no machine answered".into());
        }
        return Ok(fleet::announce::table(&rows).trim_end().to_owned());
    }
    let mut out = String::new();
    for r in &rows {
        writeln!(out, "{}", serde_json::to_string(r)?)?;
    }
    Ok(out.trim_end().to_owned())
}
