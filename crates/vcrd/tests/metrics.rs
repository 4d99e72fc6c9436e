//! The metrics page read by an independent parser (Python's `prometheus_client`, as a
//! Prometheus server would): it parses as OpenMetrics, and its final figures are the run
//! summary's.

#![allow(clippy::unwrap_used, clippy::expect_used)]
// Counters and flags are whole numbers: exact comparison is what the test means.
#![allow(clippy::float_cmp)]

mod support;

use std::path::PathBuf;
use std::process::Command;

use support::{Daemon, one_at_a_time, python_with};

#[test]
fn prometheus_client_reads_the_metrics_page_and_its_final_figures_are_the_summarys() {
    let _one = one_at_a_time();
    let Some(python) = python_with("prometheus_client", "prometheus_client") else {
        return;
    };
    let dir = std::env::temp_dir().join(format!("vcr-metrics-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("metrics.toml");
    std::fs::write(
        &config,
        "[metrics]\nenabled = true\nlisten = \"127.0.0.1:0\"\nfinal_scrape_s = 30.0\n",
    )
    .unwrap();
    let daemon = Daemon::sim_with_config(&config, &["--duration", "4"]);
    let url = daemon.wait_for("the metrics address", |l| {
        l.split("metrics on ").nth(1).map(str::to_owned)
    });
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/clients/metrics_scrape.py");
    let scraper = Command::new(&python).arg(script).arg(&url).output();
    let summary = daemon.finished();
    let out = scraper.unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let page: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let at = |k: &str| {
        page[k]
            .as_f64()
            .unwrap_or_else(|| panic!("no {k} on the page: {page}"))
    };
    assert!(
        page["content_type"]
            .as_str()
            .unwrap()
            .starts_with("application/openmetrics-text")
    );
    assert_eq!(at("vcr_running{}"), 0.0, "the last page is the final one");
    for (metric, key) in [
        ("vcr_control_ticks_total{}", "ticks"),
        ("vcr_telemetry_received_total{}", "telemetry_received"),
        ("vcr_commands_sent_total{}", "commands_sent"),
        ("vcr_commands_dropped_total{}", "commands_dropped"),
    ] {
        assert_eq!(
            at(metric),
            summary[key].as_f64().unwrap(),
            "{metric} against {key}"
        );
    }
    // The histogram: cumulative, its +Inf bucket its count, every tick up to the last report.
    let count = at("vcr_control_tick_lateness_seconds_count{}");
    assert_eq!(
        at("vcr_control_tick_lateness_seconds_bucket{le=+Inf}"),
        count
    );
    assert!(count > 0.0 && count <= at("vcr_control_ticks_total{}"));
    assert!(at("vcr_control_tick_lateness_seconds_bucket{le=0.0001}") <= count);
    assert_eq!(at("vcr_ready{}"), 1.0);
    assert!(
        at("vcr_link_uplink_delay_seconds{}") > 0.1,
        "the simulated link's 250 ms"
    );
    assert_eq!(at("vcr_safety_reason{reason=estop}"), 0.0);
    assert!(at("vcr_thread_cpu_seconds_total{thread=vcr-control}") > 0.0);
}
