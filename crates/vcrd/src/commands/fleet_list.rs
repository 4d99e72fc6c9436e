//! `vcrd fleet`: the fleet as the configuration's Zenoh session reaches it — the machines
//! whose liveliness tokens are declared, each asked for its announcement — as a table, as
//! JSON lines, or (`--window`) on the operations centre's board, surveyed again each second on
//! the `vcr-fleet-survey` thread while the board shows the latest.

use std::fmt::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use fleet::board::FleetBoard;
use fleet_zenoh::OpenSession as _;
use window::fleet_board::{BoardOptions, FleetShown, FleetSlot};

/// How often the board's survey runs again, at most.
const SURVEY_EVERY: Duration = Duration::from_secs(1);

pub fn run(a: &crate::args::FleetArgs) -> anyhow::Result<String> {
    let (config, _) = config::read(a.config.as_deref())?;
    let session = config
        .link
        .zenoh
        .open()
        .context("joining the fleet (`[link.zenoh]`)")?;
    let timeout = Duration::from_secs_f64(a.timeout_s);
    if a.window {
        return board(a, &config, session, timeout);
    }
    let rows = fleet_zenoh::survey(&session, timeout)?;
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

/// The board in its window on this thread, the survey on its own, until either ends.
fn board(
    a: &crate::args::FleetArgs,
    config: &config::Config,
    session: fleet_zenoh::Session,
    timeout: Duration,
) -> anyhow::Result<String> {
    let stop = super::stop_flag(a.end.exit_on_stdin_close)?;
    let until = a
        .end
        .duration
        .map(|s| Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let slot = FleetSlot::default();
    let survey = {
        let (slot, stop) = (slot.clone(), stop.clone());
        std::thread::Builder::new()
            .name("vcr-fleet-survey".into())
            .spawn(move || survey_loop(&session, (timeout, until), &slot, &stop))?
    };
    let options = BoardOptions {
        title: "vcr fleet".into(),
        width: config.window.width,
        height: config.window.height,
    };
    let shown = window::fleet_board::run(options, slot, stop.clone());
    stop.store(true, Ordering::SeqCst);
    let board = survey
        .join()
        .map_err(|_| anyhow::anyhow!("the fleet's survey stopped unexpectedly"))?;
    let summary = serde_json::json!({
        "board": shown.context("the fleet's board")?,
        "machines": board.summary(),
    });
    Ok(serde_json::to_string_pretty(&summary)?)
}

/// Surveys the fleet each second into the board's slot until `stop` (which it sets itself at
/// `until`, ending the board too); says each change of the board in one line.
fn survey_loop(
    session: &fleet_zenoh::Session,
    (timeout, until): (Duration, Option<Instant>),
    slot: &FleetSlot,
    stop: &AtomicBool,
) -> FleetBoard {
    let mut board = FleetBoard::default();
    let mut said = String::new();
    let since = Instant::now();
    while !stop.load(Ordering::SeqCst) {
        if until.is_some_and(|u| Instant::now() >= u) {
            stop.store(true, Ordering::SeqCst);
            break;
        }
        let started = Instant::now();
        let surveyed = fleet_zenoh::survey(session, timeout);
        let now_s = since.elapsed().as_secs_f64();
        let error = match surveyed {
            Ok(rows) => {
                board.update(rows, now_s);
                None
            }
            Err(e) => Some(e.to_string()),
        };
        let summary = board.summary();
        if summary != said {
            tracing::info!("fleet: {summary}");
            said = summary;
        }
        if let Ok(mut s) = slot.lock() {
            *s = FleetShown {
                rows: board.rows(now_s),
                surveyed: Some(Instant::now()),
                error,
            };
        }
        std::thread::sleep(SURVEY_EVERY.saturating_sub(started.elapsed()));
    }
    board
}
