//! The daemon's logs: structured events (`tracing`) with levels, to the journal with their
//! fields when systemd runs the daemon (it sets `JOURNAL_STREAM`), to stderr otherwise as
//! plain lines: the message alone, with `warning: ` or `error: ` before those levels.
//! `VCRD_LOG` sets the levels (`warn`, `vcrd=debug,winit=warn`, …; by default `vcrd` at
//! `info`, the station's runtime and both sides of the site's sensing too, and the other libraries at
//! `error`).

use std::fmt;

use tracing::{Event, Level, Subscriber};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::{FmtContext, FormatEvent, FormatFields};
use tracing_subscriber::layer::SubscriberExt as _;
use tracing_subscriber::registry::LookupSpan;
use tracing_subscriber::util::SubscriberInitExt as _;
use tracing_subscriber::{Layer as _, field::Visit};

/// Sets the process's logger once; a second call changes nothing.
pub fn init() {
    let filter = std::env::var("VCRD_LOG")
        .ok()
        .and_then(|s| s.parse::<Targets>().ok())
        .unwrap_or_else(|| {
            // The daemon's own lines; of the libraries' (winit's X11 notes among them), errors.
            Targets::new()
                .with_default(Level::ERROR)
                .with_target("vcrd", Level::INFO)
                .with_target("station", Level::INFO)
                .with_target("site_sensors", Level::INFO)
                .with_target("site_view", Level::INFO)
        });
    let journal = std::env::var_os("JOURNAL_STREAM")
        .is_some()
        .then(|| tracing_journald::layer().ok())
        .flatten();
    let registry = tracing_subscriber::registry();
    let _ = match journal {
        Some(j) => registry
            .with(
                // Fields as the status line names them (`journalctl REASONS=display`), not
                // under the library's `F_` prefix.
                j.with_syslog_identifier("vcrd".into())
                    .with_field_prefix(None)
                    .with_filter(filter),
            )
            .try_init(),
        None => registry
            .with(
                tracing_subscriber::fmt::layer()
                    .event_format(Plain)
                    .with_writer(std::io::stderr)
                    .with_filter(filter),
            )
            .try_init(),
    };
}

/// A line on stderr: the message, after `warning: ` or `error: ` for those levels.
struct Plain;

impl<S, N> FormatEvent<S, N> for Plain
where
    S: Subscriber + for<'a> LookupSpan<'a>,
    N: for<'a> FormatFields<'a> + 'static,
{
    fn format_event(
        &self,
        _ctx: &FmtContext<'_, S, N>,
        mut writer: Writer<'_>,
        event: &Event<'_>,
    ) -> fmt::Result {
        let prefix = match *event.metadata().level() {
            Level::ERROR => "error: ",
            Level::WARN => "warning: ",
            _ => "",
        };
        let mut message = MessageField(String::new());
        event.record(&mut message);
        writeln!(writer, "{prefix}{}", message.0)
    }
}

/// The event's message field alone.
struct MessageField(String);

impl Visit for MessageField {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }

    fn record_str(&mut self, field: &tracing::field::Field, value: &str) {
        if field.name() == "message" {
            value.clone_into(&mut self.0);
        }
    }
}
