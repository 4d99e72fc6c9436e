//! `vcrd check-config [FILE]`: reads a configuration as `vcrd run` would (FILE, or the
//! installed `/etc/vcr/vcrd.toml`, or the defaults), and checks it and every file it names —
//! the robot description, the input script or scenario, the link key, the live view's TLS
//! files, the recording directory — without starting anything or writing anything
//! (`config::read` and `config::check_files`, which `run` calls too).

/// The subcommand: one line on success, the error (naming the key or file) otherwise.
pub fn run(a: &crate::args::CheckConfigArgs) -> anyhow::Result<String> {
    let (config, from) = config::read(a.file.as_deref())?;
    config::check_files(&config)?;
    Ok(match from {
        Some(p) => format!("{}: ok", p.display()),
        None => "no configuration file: the defaults are ok".to_owned(),
    })
}
