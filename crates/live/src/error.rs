//! What can go wrong starting the live view or showing a recording again.

/// Why the live server, its gate, the view thread or a replay could not do its job.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// A configuration or argument out of bounds, named.
    #[error("{0}")]
    Invalid(String),
    #[error(
        "live view: cannot listen on {host}:{port}: {why} (set live.port, or live.enabled = false)"
    )]
    Listen {
        host: String,
        port: u16,
        why: String,
    },
    #[error("live view: starting the TLS gate: {0}")]
    Tls(String),
    #[error("{what}: {source}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    #[error("channel {topic}: {why}")]
    Channel { topic: String, why: String },
    #[error(transparent)]
    Replay(#[from] record::replay::ReplayError),
    #[error(transparent)]
    Assets(#[from] assets::AssetError),
    #[error(transparent)]
    Render(#[from] render::RenderError),
    #[error(transparent)]
    Png(#[from] render::PngError),
}

impl LiveError {
    pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Self::Io { what, source }
    }
}
