//! The gate every live client passes through: a TCP front on the configured address that caps
//! the number of clients, bounds the size and rate of what each sends, and slows down repeated
//! bad tokens, in front of the Foxglove server on a loopback port of its own. Beyond loopback
//! it also speaks TLS (rustls) and lets a WebSocket upgrade through only with the configured
//! token, given as `?token=` in the URL (as the Foxglove app's connection string carries it) or
//! as an `Authorization: Bearer` header.

use std::collections::HashMap;
use std::net::IpAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use serde::Serialize;
use tokio::io::{AsyncRead, AsyncReadExt as _, AsyncWrite, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};

use crate::LiveError;
use crate::config::{LiveConfig, is_loopback};

/// Longest request head accepted before the upgrade.
const MAX_HEAD: usize = 16 * 1024;
/// Largest WebSocket frame a client may send: a panel's message is a few hundred bytes.
pub const MAX_CLIENT_FRAME_BYTES: u64 = 64 * 1024;
/// Frames a second a client may send, on average, and in a burst (a panel publishes at
/// 20–60 Hz); faster senders are slowed to this rate, not served faster.
pub const CLIENT_FRAMES_PER_S: f64 = 200.0;
const CLIENT_FRAME_BURST: f64 = 100.0;
/// Bad tokens from one address: answered at once the first time, then after 0.25 s, doubling
/// up to this.
const MAX_BAD_TOKEN_DELAY: Duration = Duration::from_secs(8);
/// A bad-token count is forgotten after this long without another.
const BAD_TOKEN_MEMORY: Duration = Duration::from_secs(600);
/// Addresses whose bad tokens are remembered at most (the oldest are forgotten first).
const BAD_TOKEN_ADDRESSES: usize = 1024;

/// What the gate refused or slowed, for the summary.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LiveStats {
    /// Connections refused because `live.max_clients` were connected.
    pub clients_refused: u64,
    /// Upgrades refused for a missing or wrong token.
    pub bad_tokens: u64,
    /// Connections closed for a frame beyond [`MAX_CLIENT_FRAME_BYTES`].
    pub frames_too_large: u64,
    /// Frames held back to keep a client within [`CLIENT_FRAMES_PER_S`].
    pub frames_throttled: u64,
}

#[derive(Debug, Default)]
struct Counters {
    clients_refused: AtomicU64,
    bad_tokens: AtomicU64,
    frames_too_large: AtomicU64,
    frames_throttled: AtomicU64,
}

impl Counters {
    fn snapshot(&self) -> LiveStats {
        LiveStats {
            clients_refused: self.clients_refused.load(Ordering::Relaxed),
            bad_tokens: self.bad_tokens.load(Ordering::Relaxed),
            frames_too_large: self.frames_too_large.load(Ordering::Relaxed),
            frames_throttled: self.frames_throttled.load(Ordering::Relaxed),
        }
    }
}

/// A running gate.
pub struct Gate {
    accept: tokio::task::JoinHandle<()>,
    port: u16,
    counters: Arc<Counters>,
}

impl std::fmt::Debug for Gate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Gate").field("port", &self.port).finish()
    }
}

fn tls_config(config: &LiveConfig) -> Result<rustls::ServerConfig, LiveError> {
    let certs = CertificateDer::pem_file_iter(&config.tls_cert)
        .and_then(|i| i.collect::<Result<Vec<_>, _>>())
        .map_err(|e| LiveError::Tls(format!("live.tls_cert {}: {e}", config.tls_cert)))?;
    if certs.is_empty() {
        return Err(LiveError::Tls(format!(
            "live.tls_cert {}: no certificate in it",
            config.tls_cert
        )));
    }
    let key = PrivateKeyDer::from_pem_file(&config.tls_key)
        .map_err(|e| LiveError::Tls(format!("live.tls_key {}: {e}", config.tls_key)))?;
    // ring rather than aws-lc-rs (no post-quantum key exchange, hence the deprecation): it
    // needs no C toolchain beyond cc, and the loopback default does not use TLS at all.
    #[allow(deprecated)]
    let provider = rustls::crypto::ring::default_provider();
    rustls::ServerConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .map_err(|e| LiveError::Tls(e.to_string()))?
        .with_no_client_auth()
        .with_single_cert(certs, key)
        .map_err(|e| {
            LiveError::Tls(format!(
                "live.tls_cert and live.tls_key do not make a usable identity: {e}"
            ))
        })
}

/// What every connection shares.
struct GateShared {
    tls: Option<tokio_rustls::TlsAcceptor>,
    token: Option<String>,
    inner_port: u16,
    max_clients: usize,
    active: AtomicUsize,
    counters: Arc<Counters>,
    bad_tokens: Mutex<BadTokens>,
}

/// One connection's place among the active ones, given back when it ends.
struct Slot<'a>(&'a AtomicUsize);

impl Drop for Slot<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

impl Gate {
    /// Listens on the configured address for the Foxglove server on `inner_port`, on
    /// `runtime` (the server's own).
    pub fn start(
        config: &LiveConfig,
        inner_port: u16,
        runtime: &tokio::runtime::Handle,
    ) -> Result<Self, LiveError> {
        let beyond = !is_loopback(&config.host);
        let tls = if beyond {
            Some(tokio_rustls::TlsAcceptor::from(Arc::new(tls_config(
                config,
            )?)))
        } else {
            None
        };
        let listener = runtime
            .block_on(TcpListener::bind((config.host.as_str(), config.port)))
            .map_err(|e| LiveError::Listen {
                host: config.host.clone(),
                port: config.port,
                why: e.to_string(),
            })?;
        let port = listener
            .local_addr()
            .map_err(LiveError::io("reading the gate's port"))?
            .port();
        let counters = Arc::new(Counters::default());
        let shared = Arc::new(GateShared {
            tls,
            token: beyond.then(|| config.token.clone()),
            inner_port,
            max_clients: config.max_clients,
            active: AtomicUsize::new(0),
            counters: counters.clone(),
            bad_tokens: Mutex::new(BadTokens::default()),
        });
        let accept = runtime.spawn(async move {
            while let Ok((stream, from)) = listener.accept().await {
                let shared = shared.clone();
                tokio::spawn(async move {
                    // A failed or refused client only loses its own connection.
                    let _ = accept(shared, stream, from.ip()).await;
                });
            }
        });
        Ok(Self {
            accept,
            port,
            counters,
        })
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    pub fn stats(&self) -> LiveStats {
        self.counters.snapshot()
    }

    /// Stops accepting; the connections end with the runtime.
    pub fn stop(self) {
        self.accept.abort();
    }
}

async fn accept(shared: Arc<GateShared>, stream: TcpStream, from: IpAddr) -> std::io::Result<()> {
    if shared.active.fetch_add(1, Ordering::SeqCst) >= shared.max_clients {
        shared.active.fetch_sub(1, Ordering::SeqCst);
        shared
            .counters
            .clients_refused
            .fetch_add(1, Ordering::Relaxed);
        let mut stream = stream;
        stream
            .write_all(b"HTTP/1.1 503 Service Unavailable\r\nContent-Length: 0\r\nConnection: close\r\n\r\n")
            .await?;
        return stream.shutdown().await;
    }
    let _slot = Slot(&shared.active);
    match &shared.tls {
        Some(acceptor) => serve(&shared, acceptor.accept(stream).await?, from).await,
        None => serve(&shared, stream, from).await,
    }
}

/// Reads the request head, checks the token where one is needed, then relays both ways with
/// the client's frames bounded.
async fn serve<S: AsyncRead + AsyncWrite + Unpin + Send + 'static>(
    shared: &GateShared,
    mut client: S,
    from: IpAddr,
) -> std::io::Result<()> {
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 2048];
    let end = loop {
        let n = client.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        head.extend_from_slice(&buf[..n]);
        if let Some(i) = head.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        if head.len() > MAX_HEAD {
            client
                .write_all(
                    b"HTTP/1.1 431 Request Header Fields Too Large\r\nConnection: close\r\n\r\n",
                )
                .await?;
            return Ok(());
        }
    };
    if let Some(token) = &shared.token {
        if !authorized(&head[..end], token) {
            shared.counters.bad_tokens.fetch_add(1, Ordering::Relaxed);
            let delay = shared
                .bad_tokens
                .lock()
                .map_or(MAX_BAD_TOKEN_DELAY, |mut b| b.delay(from, Instant::now()));
            tokio::time::sleep(delay).await;
            client
                .write_all(
                    b"HTTP/1.1 401 Unauthorized\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
                )
                .await?;
            return client.shutdown().await;
        }
        if let Ok(mut b) = shared.bad_tokens.lock() {
            b.forget(from);
        }
    }
    let mut inner = TcpStream::connect(("127.0.0.1", shared.inner_port)).await?;
    inner.write_all(&head).await?;
    let (client_rx, client_tx) = tokio::io::split(client);
    let (inner_rx, inner_tx) = inner.into_split();
    // Whichever direction ends first ends the connection.
    let (done_tx, mut done_rx) = tokio::sync::mpsc::channel::<()>(2);
    let counters = shared.counters.clone();
    let up = {
        let done = done_tx.clone();
        tokio::spawn(async move {
            let _ = bounded_frames(client_rx, inner_tx, &counters, &head[end + 4..]).await;
            let _ = done.send(()).await;
        })
    };
    let down = tokio::spawn(async move {
        let (mut r, mut w) = (inner_rx, client_tx);
        let _ = tokio::io::copy(&mut r, &mut w).await;
        let _ = done_tx.send(()).await;
    });
    let _ = done_rx.recv().await;
    up.abort();
    down.abort();
    Ok(())
}

/// Relays the client's WebSocket frames to the server: a frame beyond the size limit closes
/// the connection; frames beyond the rate are held back. `early` is what arrived with the
/// request head.
async fn bounded_frames<R: AsyncRead + Unpin, W: AsyncWrite + Unpin>(
    mut from: R,
    mut to: W,
    counters: &Counters,
    early: &[u8],
) -> std::io::Result<()> {
    let mut frames = FrameLimit::new(MAX_CLIENT_FRAME_BYTES);
    let mut bucket = TokenBucket::new(CLIENT_FRAMES_PER_S, CLIENT_FRAME_BURST, Instant::now());
    let mut buf = vec![0u8; 16 * 1024];
    let mut chunk = early.to_vec();
    loop {
        if !chunk.is_empty() {
            let Ok(started) = frames.feed(&chunk) else {
                counters.frames_too_large.fetch_add(1, Ordering::Relaxed);
                return Err(std::io::Error::other(
                    "a client frame beyond the size limit",
                ));
            };
            for _ in 0..started {
                if let Some(wait) = bucket.take(Instant::now()) {
                    counters.frames_throttled.fetch_add(1, Ordering::Relaxed);
                    tokio::time::sleep(wait).await;
                }
            }
            to.write_all(&chunk).await?;
        }
        let n = from.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        chunk.clear();
        chunk.extend_from_slice(&buf[..n]);
    }
}

/// Follows WebSocket frame boundaries in a byte stream (RFC 6455 §5.2) to bound frame sizes.
#[derive(Debug)]
pub struct FrameLimit {
    max_payload: u64,
    header: [u8; 14],
    have: usize,
    /// Payload bytes of the current frame still to come; `None` while in a header.
    left: Option<u64>,
}

/// A frame larger than the limit began.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameTooLarge(pub u64);

impl FrameLimit {
    pub fn new(max_payload: u64) -> Self {
        Self {
            max_payload,
            header: [0; 14],
            have: 0,
            left: None,
        }
    }

    /// Takes the next bytes of the stream; returns how many frame headers they completed.
    pub fn feed(&mut self, mut bytes: &[u8]) -> Result<usize, FrameTooLarge> {
        let mut started = 0;
        while !bytes.is_empty() {
            if let Some(left) = self.left {
                let n = (left.min(bytes.len() as u64)) as usize;
                bytes = &bytes[n..];
                let left = left - n as u64;
                self.left = (left > 0).then_some(left);
                continue;
            }
            self.header[self.have] = bytes[0];
            self.have += 1;
            bytes = &bytes[1..];
            if self.have < 2 {
                continue;
            }
            let b1 = self.header[1];
            let ext = match b1 & 0x7f {
                126 => 2,
                127 => 8,
                _ => 0,
            };
            let mask = if b1 & 0x80 != 0 { 4 } else { 0 };
            if self.have < 2 + ext + mask {
                continue;
            }
            let len = match ext {
                2 => u64::from(u16::from_be_bytes([self.header[2], self.header[3]])),
                8 => u64::from_be_bytes(self.header[2..10].try_into().unwrap_or_default()),
                _ => u64::from(b1 & 0x7f),
            };
            if len > self.max_payload {
                return Err(FrameTooLarge(len));
            }
            self.have = 0;
            self.left = (len > 0).then_some(len);
            started += 1;
        }
        Ok(started)
    }
}

/// A token bucket: `take` says how long to wait before the next frame may go.
#[derive(Debug)]
struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    at: Instant,
}

impl TokenBucket {
    fn new(rate: f64, burst: f64, now: Instant) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            at: now,
        }
    }

    fn take(&mut self, now: Instant) -> Option<Duration> {
        let dt = now.saturating_duration_since(self.at).as_secs_f64();
        self.at = now;
        self.tokens = (self.tokens + dt * self.rate).min(self.burst) - 1.0;
        (self.tokens < 0.0).then(|| Duration::from_secs_f64(-self.tokens / self.rate))
    }
}

/// Bad tokens by address, for slowing down guessing.
#[derive(Debug, Default)]
struct BadTokens {
    by_address: HashMap<IpAddr, (u32, Instant)>,
}

impl BadTokens {
    /// Counts a bad token from `from`; returns how long to wait before answering it.
    fn delay(&mut self, from: IpAddr, now: Instant) -> Duration {
        if self.by_address.len() >= BAD_TOKEN_ADDRESSES
            && !self.by_address.contains_key(&from)
            && let Some(oldest) = self
                .by_address
                .iter()
                .min_by_key(|(_, v)| v.1)
                .map(|(k, _)| *k)
        {
            self.by_address.remove(&oldest);
        }
        let e = self.by_address.entry(from).or_insert((0, now));
        if now.saturating_duration_since(e.1) > BAD_TOKEN_MEMORY {
            e.0 = 0;
        }
        e.0 += 1;
        e.1 = now;
        match e.0 {
            1 => Duration::ZERO,
            n => (Duration::from_millis(250) * 2u32.saturating_pow((n - 2).min(10)))
                .min(MAX_BAD_TOKEN_DELAY),
        }
    }

    fn forget(&mut self, from: IpAddr) {
        self.by_address.remove(&from);
    }
}

/// Whether a request head carries the token, in its query or an `Authorization` header.
pub fn authorized(head: &[u8], token: &str) -> bool {
    let Ok(head) = std::str::from_utf8(head) else {
        return false;
    };
    let mut lines = head.split("\r\n");
    let target = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .unwrap_or_default();
    let from_query = target
        .split_once('?')
        .map(|(_, q)| q)
        .unwrap_or_default()
        .split('&')
        .filter_map(|kv| kv.strip_prefix("token="));
    let from_header = lines.filter_map(|l| {
        let (k, v) = l.split_once(':')?;
        k.trim()
            .eq_ignore_ascii_case("authorization")
            .then(|| v.trim().strip_prefix("Bearer "))
            .flatten()
    });
    from_query
        .chain(from_header)
        .any(|given| same(given.as_bytes(), token.as_bytes()))
}

/// Comparison in time independent of where the strings differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    const TOKEN: &str = "0123456789abcdef";

    #[test]
    fn only_the_right_token_is_let_through() {
        let get = |target: &str, extra: &str| {
            format!("GET {target} HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\n{extra}")
        };
        assert!(authorized(
            get("/?token=0123456789abcdef", "").as_bytes(),
            TOKEN
        ));
        assert!(authorized(
            get("/?a=1&token=0123456789abcdef", "").as_bytes(),
            TOKEN
        ));
        assert!(authorized(
            get("/", "authorization: Bearer 0123456789abcdef").as_bytes(),
            TOKEN
        ));
        assert!(!authorized(get("/", "").as_bytes(), TOKEN));
        assert!(!authorized(
            get("/?token=0123456789abcdeF", "").as_bytes(),
            TOKEN
        ));
        assert!(!authorized(
            get("/?token=0123456789abcde", "").as_bytes(),
            TOKEN
        ));
        assert!(!authorized(
            get("/?xtoken=0123456789abcdef", "").as_bytes(),
            TOKEN
        ));
        assert!(!authorized(&[0xff, 0xfe], TOKEN));
    }

    /// A masked client frame with `len` payload bytes.
    fn frame(len: usize) -> Vec<u8> {
        let mut f = vec![0x82];
        match len {
            0..=125 => f.push(0x80 | len as u8),
            126..=65535 => {
                f.push(0x80 | 126);
                f.extend_from_slice(&(len as u16).to_be_bytes());
            }
            _ => {
                f.push(0x80 | 127);
                f.extend_from_slice(&(len as u64).to_be_bytes());
            }
        }
        f.extend_from_slice(&[1, 2, 3, 4]);
        f.extend(std::iter::repeat_n(7u8, len));
        f
    }

    #[test]
    fn frame_boundaries_are_followed_across_any_split_and_big_frames_refused() {
        let stream: Vec<u8> = [frame(0), frame(5), frame(300), frame(70_000 - 6_000)].concat();
        for split in [1, 2, 3, 7, 100, stream.len()] {
            let mut f = FrameLimit::new(MAX_CLIENT_FRAME_BYTES);
            let frames: usize = stream.chunks(split).map(|c| f.feed(c).unwrap()).sum();
            assert_eq!(frames, 4, "split {split}");
        }
        let mut f = FrameLimit::new(MAX_CLIENT_FRAME_BYTES);
        assert_eq!(f.feed(&frame(70_000)[..20]), Err(FrameTooLarge(70_000)));
    }

    #[test]
    fn the_bucket_allows_the_burst_then_the_rate() {
        let t0 = Instant::now();
        let mut b = TokenBucket::new(100.0, 10.0, t0);
        assert!((0..10).all(|_| b.take(t0).is_none()));
        let wait = b.take(t0).unwrap();
        assert!((wait.as_secs_f64() - 0.01).abs() < 1e-9, "{wait:?}");
        assert!(b.take(t0 + Duration::from_secs(1)).is_none());
    }

    #[test]
    fn repeated_bad_tokens_wait_longer_each_time_and_a_good_one_forgets() {
        let mut b = BadTokens::default();
        let ip: IpAddr = "192.0.2.1".parse().unwrap();
        let now = Instant::now();
        let delays: Vec<_> = (0..8).map(|_| b.delay(ip, now)).collect();
        assert_eq!(delays[0], Duration::ZERO);
        assert_eq!(delays[1], Duration::from_millis(250));
        assert_eq!(delays[2], Duration::from_millis(500));
        assert_eq!(delays[7], MAX_BAD_TOKEN_DELAY);
        let other: IpAddr = "192.0.2.2".parse().unwrap();
        assert_eq!(b.delay(other, now), Duration::ZERO, "per address");
        b.forget(ip);
        assert_eq!(b.delay(ip, now), Duration::ZERO);
    }
}
