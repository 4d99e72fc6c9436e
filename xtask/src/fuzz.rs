//! `cargo xtask fuzz [--secs N] [--dev] [TARGET...]`: runs every cargo-fuzz target (or those
//! named) for a bounded time each, from the seeds kept in `fuzz/seeds/TARGET` and the corpus it
//! grows in `fuzz/corpus/TARGET`. `--dev` builds them unoptimised: a fraction of the build's
//! time, for runs of seconds (CI's), where the build, not the inputs tried, takes the time. Needs a nightly toolchain and cargo-fuzz; says so, and succeeds,
//! where they are missing. A crash fails it and names the input that crashed, which then
//! becomes a regression test.

use std::path::Path;
use std::process::Command;

use anyhow::{Context as _, bail};

fn nightly_cargo(dir: &Path, args: &[&str]) -> Command {
    let mut c = Command::new("cargo");
    c.arg("+nightly").args(args).current_dir(dir);
    // The outer `cargo xtask` sets a toolchain for its children; this one picks its own.
    c.env_remove("RUSTUP_TOOLCHAIN").env_remove("CARGO");
    c
}

fn available(dir: &Path) -> Result<(), &'static str> {
    let ok = |args: &[&str]| {
        nightly_cargo(dir, args)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !ok(&["--version"]) {
        return Err("no nightly toolchain (rustup toolchain install nightly)");
    }
    if !ok(&["fuzz", "--version"]) {
        return Err("no cargo-fuzz (cargo install cargo-fuzz)");
    }
    Ok(())
}

pub fn fuzz(root: &Path, args: &[String]) -> anyhow::Result<()> {
    let mut secs = 30u64;
    let mut named = Vec::new();
    let mut profile: &[&str] = &[];
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--secs" {
            secs = it.next().context("--secs needs a number")?.parse()?;
        } else if a == "--dev" {
            profile = &["--dev"];
        } else {
            named.push(a.clone());
        }
    }
    let dir = root.join("fuzz");
    if let Err(why) = available(&dir) {
        eprintln!("fuzz: skipped: {why}");
        return Ok(());
    }
    let list = nightly_cargo(&dir, &["fuzz", "list"]).output()?;
    let all: Vec<String> = String::from_utf8(list.stdout)?
        .lines()
        .map(str::to_owned)
        .collect();
    let targets: Vec<String> = if named.is_empty() {
        all
    } else {
        for n in &named {
            if !all.contains(n) {
                bail!("no fuzz target {n} (there are: {})", all.join(", "));
            }
        }
        named
    };
    // One build for every target: without a sanitizer (the code under test is safe Rust; a
    // sanitizer build of the daemon's dependencies takes many times longer), with debug
    // assertions, so that overflows count as crashes.
    let build = nightly_cargo(
        &dir,
        &["fuzz", "build", "--sanitizer", "none", "--debug-assertions"],
    )
    .args(profile)
    .status()?;
    if !build.success() {
        bail!("building the fuzz targets failed");
    }
    let mut failed = Vec::new();
    for t in &targets {
        let corpus = dir.join("corpus").join(t);
        let seeds = dir.join("seeds").join(t);
        std::fs::create_dir_all(&corpus)?;
        std::fs::create_dir_all(&seeds)?;
        eprintln!("fuzz: {t} for {secs} s");
        let status = nightly_cargo(
            &dir,
            &["fuzz", "run", "--sanitizer", "none", "--debug-assertions"],
        )
        .args(profile)
        .arg(t)
        .arg(&corpus)
        .arg(&seeds)
        .args([
            "--",
            &format!("-max_total_time={secs}"),
            "-rss_limit_mb=2048",
            "-max_len=65536",
            "-print_final_stats=1",
        ])
        .status()?;
        if !status.success() {
            failed.push(t.clone());
        }
    }
    if !failed.is_empty() {
        bail!(
            "fuzz targets crashed: {} (the inputs are under fuzz/artifacts/)",
            failed.join(", ")
        );
    }
    eprintln!("fuzz: {} targets, {secs} s each, no crash", targets.len());
    Ok(())
}
