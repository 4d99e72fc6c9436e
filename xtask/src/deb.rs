//! `cargo xtask deb`: the Debian package of the daemon (cargo-deb): the release binary, the
//! systemd unit, the `vcr` system user, udev rules, the CPU idle request's tmpfiles line, the
//! default configuration as a conffile (recording to `/var/lib/vcr/recordings`) and the docs;
//! then Debian's `lintian` on it, which must find no error.

use std::path::Path;
use std::process::Command;

use anyhow::{Context as _, bail};

fn run(c: &mut Command, what: &str) -> anyhow::Result<()> {
    let ok = c.status().with_context(|| what.to_owned())?.success();
    if !ok {
        bail!("{what} failed");
    }
    Ok(())
}

pub fn deb(root: &Path) -> anyhow::Result<()> {
    let installed = Command::new("cargo")
        .args(["deb", "--version"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !installed {
        bail!("cargo-deb is not installed: cargo install cargo-deb --locked");
    }
    run(
        Command::new("cargo").current_dir(root).args([
            "build",
            "--release",
            "-p",
            "vcrd",
            "--features",
            "gamepad",
        ]),
        "building vcrd",
    )?;
    let defaults = Command::new(root.join("target/release/vcrd"))
        .args(["run", "--print-default-config"])
        .output()
        .context("vcrd run --print-default-config")?;
    let text = String::from_utf8(defaults.stdout)?;
    let installed_text = text.replacen(
        "dir = \"recordings\"",
        "dir = \"/var/lib/vcr/recordings\"",
        1,
    );
    if installed_text == text {
        bail!("the default configuration no longer names `dir = \"recordings\"`");
    }
    let dir = root.join("target/deb");
    std::fs::create_dir_all(&dir)?;
    std::fs::write(dir.join("vcrd.toml"), installed_text + "\n")?;
    run(
        Command::new("cargo")
            .current_dir(root)
            .args(["deb", "-p", "vcrd", "--no-build", "--strip", "--output"])
            .arg(&dir),
        "cargo deb",
    )?;
    let package = std::fs::read_dir(&dir)?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|e| e == "deb"))
        .context("no .deb was written")?;
    eprintln!("built {}", package.display());
    run(
        Command::new("lintian")
            .args(["--fail-on", "error", "--no-tag-display-limit"])
            .arg(&package),
        "lintian (apt-get install lintian)",
    )
}
