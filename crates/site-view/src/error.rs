//! Why a part of the site's view could not start, each kind with what it was doing.

/// What went wrong while starting a camera's receiver, the world's or the overlay watch.
#[derive(Debug, thiserror::Error)]
pub enum SiteViewError {
    /// A socket, a file or a thread the operating system refused.
    #[error("{what}")]
    Io {
        what: String,
        #[source]
        source: std::io::Error,
    },
    /// A camera's SDP that is not one.
    #[error("{what}")]
    Sdp {
        what: String,
        #[source]
        source: video::VideoError,
    },
    /// `depth.listen` is not a `host:port`.
    #[error("depth.listen = {value:?}")]
    Listen {
        value: String,
        #[source]
        source: std::net::AddrParseError,
    },
    /// The simulated cameras or depth sensor.
    #[error("{what}")]
    Simulated {
        what: &'static str,
        #[source]
        source: site_sensors::CameraError,
    },
    /// The configuration or a file it names could not be used.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// What is refused, in words.
    #[error("{0}")]
    Refused(String),
    #[error(transparent)]
    Key(#[from] wire::auth::KeyError),
    /// A socket's setting or address the system would not give.
    #[error(transparent)]
    Socket(#[from] std::io::Error),
}

impl SiteViewError {
    /// An IO error with what was being done.
    pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Self::Io { what, source }
    }
}
