//! Why the station could not start or stop, with what it was doing: one error type for the
//! whole runtime, whose chain of causes the binary prints on one line.

use std::fmt::Display;

/// A cause, whatever library it came from.
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

/// What went wrong while starting, running or stopping the station.
#[derive(Debug, thiserror::Error)]
pub enum StationError {
    /// A step failed: what the station was doing, and why.
    #[error("{what}")]
    Step {
        what: String,
        #[source]
        source: Cause,
    },
    /// The configuration or a file it names could not be used.
    #[error(transparent)]
    Config(#[from] config::ConfigError),
    /// What the station refuses to do, in words.
    #[error("{0}")]
    Refused(String),
    /// The operating system refused a socket, a thread or a file.
    #[error(transparent)]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Link(#[from] wire::LinkError),
    #[error(transparent)]
    Key(#[from] wire::auth::KeyError),
    #[error(transparent)]
    Live(#[from] live::LiveError),
    #[error(transparent)]
    Record(#[from] record::RecordError),
    #[error(transparent)]
    Metrics(#[from] metrics::MetricsError),
    #[error(transparent)]
    Scenario(#[from] control::scenario::ScenarioError),
    #[error(transparent)]
    Asset(#[from] assets::AssetError),
    #[error(transparent)]
    Mesh(#[from] collision::mesh::MeshError),
    #[error(transparent)]
    Ros2(#[from] ros2::Ros2Error),
    /// A camera's receiver, the world's or the overlay watch.
    #[error(transparent)]
    SiteView(#[from] site_view::SiteViewError),
}

impl StationError {
    pub(crate) fn refused(why: impl Into<String>) -> Self {
        Self::Refused(why.into())
    }
}

/// A step's error with what the station was doing, as it is passed up.
pub(crate) trait Context<T> {
    fn context(self, what: impl Display) -> Result<T, StationError>;
    fn with_context<D: Display>(self, what: impl FnOnce() -> D) -> Result<T, StationError>;
}

impl<T, E: Into<Cause>> Context<T> for Result<T, E> {
    fn context(self, what: impl Display) -> Result<T, StationError> {
        self.map_err(|e| StationError::Step {
            what: what.to_string(),
            source: e.into(),
        })
    }
    fn with_context<D: Display>(self, what: impl FnOnce() -> D) -> Result<T, StationError> {
        self.map_err(|e| StationError::Step {
            what: what().to_string(),
            source: e.into(),
        })
    }
}

impl<T> Context<T> for Option<T> {
    fn context(self, what: impl Display) -> Result<T, StationError> {
        self.ok_or_else(|| StationError::Refused(what.to_string()))
    }
    fn with_context<D: Display>(self, what: impl FnOnce() -> D) -> Result<T, StationError> {
        self.ok_or_else(|| StationError::Refused(what().to_string()))
    }
}
