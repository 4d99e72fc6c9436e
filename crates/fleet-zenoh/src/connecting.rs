//! A link end whose session is still being opened: a Zenoh client cannot start without its
//! router (Zenoh's rule), and a station or machine must start anyway — its link alarm on, the
//! machine holding — and join the fleet the moment the router answers. The session is opened
//! on a thread of its own (`vcr-zenoh-open`), again every second until it opens; the end is
//! built on it then, and everything after goes to it.

use std::sync::mpsc::Receiver;
use std::time::Duration;

use wire::protocol::Message;
use wire::transport::{LinkError, LinkStats, Transport};

use fleet::settings::ZenohSettings;

use crate::settings::{OpenSession as _, SessionError, zerr};

/// How often an unopened session is tried again.
const RETRY: Duration = Duration::from_secs(1);

type Build<T> = Box<dyn FnOnce(zenoh::Session) -> Result<T, LinkError> + Send>;

/// A link end that is built once its session opens.
pub struct Connecting<T> {
    state: Opening<T>,
    endpoints: String,
    /// Frames dropped while there was no session.
    dropped: u64,
}

enum Opening<T> {
    Waiting {
        session: Receiver<zenoh::Session>,
        build: Build<T>,
        last_error: Option<String>,
        errors: Receiver<String>,
    },
    Open(T),
    /// The end could not be built on the session: said once, then nothing more.
    Failed(String),
}

impl<T> std::fmt::Debug for Connecting<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Connecting")
            .field("endpoints", &self.endpoints)
            .field("open", &matches!(self.state, Opening::Open(_)))
            .finish_non_exhaustive()
    }
}

impl<T: Transport> Connecting<T> {
    /// Opens a session with `settings` (checked here, so that a wrong one fails at once),
    /// trying again every second while it fails, and builds the end on it with `build`.
    pub fn open(
        settings: &ZenohSettings,
        build: impl FnOnce(zenoh::Session) -> Result<T, LinkError> + Send + 'static,
    ) -> Result<Self, SessionError> {
        settings.check()?;
        let (tx, session) = std::sync::mpsc::sync_channel(1);
        let (etx, errors) = std::sync::mpsc::sync_channel(1);
        let s = settings.clone();
        std::thread::Builder::new()
            .name("vcr-zenoh-open".into())
            .spawn(move || {
                loop {
                    match s.open() {
                        Ok(session) => {
                            let _ = tx.send(session);
                            return;
                        }
                        Err(e) => {
                            let _ = etx.try_send(e.to_string());
                        }
                    }
                    std::thread::sleep(RETRY);
                }
            })
            .map_err(zerr)?;
        Ok(Self {
            state: Opening::Waiting {
                session,
                build: Box::new(build),
                last_error: None,
                errors,
            },
            endpoints: settings.connect.join(", "),
            dropped: 0,
        })
    }

    /// The end, once its session is open.
    fn end(&mut self) -> Option<&mut T> {
        if let Opening::Waiting { session, .. } = &self.state
            && let Ok(s) = session.try_recv()
            && let Opening::Waiting { build, .. } =
                std::mem::replace(&mut self.state, Opening::Failed(String::new()))
        {
            self.state = match build(s) {
                Ok(end) => Opening::Open(end),
                Err(e) => Opening::Failed(e.to_string()),
            };
        }
        match &mut self.state {
            Opening::Open(end) => Some(end),
            _ => None,
        }
    }
}

impl<T: Transport> Transport for Connecting<T> {
    fn send(&mut self, msg: &Message) -> Result<(), LinkError> {
        match self.end() {
            Some(end) => end.send(msg),
            None => {
                self.dropped += 1;
                Ok(())
            }
        }
    }

    fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, LinkError> {
        match self.end() {
            Some(end) => end.recv(timeout),
            None => {
                std::thread::sleep(timeout.min(Duration::from_millis(10)));
                Ok(None)
            }
        }
    }

    fn stats(&self) -> LinkStats {
        match &self.state {
            Opening::Open(end) => end.stats(),
            _ => LinkStats {
                write_errors: self.dropped,
                ..LinkStats::default()
            },
        }
    }

    fn standing(&mut self) -> Option<String> {
        if let Some(end) = self.end() {
            return end.standing();
        }
        let endpoints = self.endpoints.clone();
        match &mut self.state {
            Opening::Waiting {
                last_error, errors, ..
            } => {
                if let Ok(e) = errors.try_recv() {
                    *last_error = Some(e);
                }
                Some(format!(
                    "no router reached yet ({endpoints}): {}",
                    last_error.as_deref().unwrap_or("connecting")
                ))
            }
            Opening::Failed(why) => Some(format!("the fleet's link could not start: {why}")),
            Opening::Open(_) => None,
        }
    }
}
