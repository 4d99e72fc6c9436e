//! `vcrd check-config [FILE]`: reads a configuration as `vcrd run` would (FILE, or the
//! installed `/etc/vcr/vcrd.toml`, or the defaults), and checks it and every file it names —
//! the robot description, the input script or scenario, the link key, the live view's TLS
//! files, the recording directory — without starting anything or writing anything.

use std::path::{Path, PathBuf};

use anyhow::Context as _;

use crate::config::{Config, InputKind};

/// The configuration `vcrd run` reads without `--config`, where a package installed it.
pub const INSTALLED_CONFIG: &str = "/etc/vcr/vcrd.toml";

/// The configuration in `path`, or else the installed one where it exists, or else the
/// defaults; with the file it came from.
pub fn read(path: Option<&Path>) -> anyhow::Result<(Config, Option<PathBuf>)> {
    let path = path
        .map(Path::to_path_buf)
        .or_else(|| Some(PathBuf::from(INSTALLED_CONFIG)).filter(|p| p.exists()));
    let Some(p) = path else {
        return Ok((Config::default(), None));
    };
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    let config = Config::from_toml(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
    Ok((config, Some(p)))
}

/// Checks every file the configuration names, as the daemon would need them, changing none.
pub fn check_files(config: &Config) -> anyhow::Result<()> {
    crate::daemon::load_robot(config).context("the configuration's robot")?;
    let named = |key: &str, value: &str| -> anyhow::Result<()> {
        std::fs::metadata(value)
            .map(|_| ())
            .with_context(|| format!("{key} = {value:?}"))
    };
    match config.input.kind {
        InputKind::Script => named("input.script", &config.input.script)?,
        InputKind::Scenario => named("input.scenario", &config.input.scenario)?,
        _ => {}
    }
    if !config.link.key_file.is_empty() {
        crate::config::read_key_file(Path::new(&config.link.key_file)).context("link.key_file")?;
    }
    if config.live.enabled {
        for (key, value) in [
            ("live.tls_cert", &config.live.tls_cert),
            ("live.tls_key", &config.live.tls_key),
        ] {
            if !value.is_empty() {
                named(key, value)?;
            }
        }
    }
    if config.record.enabled {
        let (key, dir) = if config.record.path.is_empty() {
            ("record.dir", PathBuf::from(&config.record.dir))
        } else {
            let p = PathBuf::from(&config.record.path);
            let parent = p.parent().map(Path::to_path_buf).unwrap_or_default();
            ("record.path", parent)
        };
        writable_dir(&dir).with_context(|| format!("{key}: {}", dir.display()))?;
    }
    Ok(())
}

/// Whether a recording could be written in `dir`: it is a writable directory, or the nearest
/// folder above it that exists is one (the recorder makes the rest).
fn writable_dir(dir: &Path) -> anyhow::Result<()> {
    let mut at = if dir.as_os_str().is_empty() {
        Path::new(".")
    } else {
        dir
    };
    while !at.exists() {
        at = match at.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
    }
    if !at.is_dir() {
        anyhow::bail!("the recording folder {} is not a directory", at.display());
    }
    nix::unistd::access(at, nix::unistd::AccessFlags::W_OK)
        .with_context(|| format!("the recording folder {} is not writable", at.display()))
}

/// The subcommand: one line on success, the error (naming the key or file) otherwise.
pub fn run(a: &crate::args::CheckConfigArgs) -> anyhow::Result<String> {
    let (config, from) = read(a.file.as_deref())?;
    check_files(&config)?;
    Ok(match from {
        Some(p) => format!("{}: ok", p.display()),
        None => "no configuration file: the defaults are ok".to_owned(),
    })
}
