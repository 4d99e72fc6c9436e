//! The gate in front of the live server when it listens beyond loopback: TLS (rustls) on the
//! public address, and a WebSocket upgrade is let through to the loopback-only Foxglove server
//! only with the configured token, given as `?token=` in the URL (as the Foxglove app's
//! connection string carries it) or as an `Authorization: Bearer` header.

use std::sync::Arc;

use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
use tokio::net::{TcpListener, TcpStream};

use crate::LiveError;
use crate::config::LiveConfig;

/// Longest request head accepted before the upgrade.
const MAX_HEAD: usize = 16 * 1024;

/// A running gate.
pub struct Gate {
    runtime: tokio::runtime::Runtime,
    port: u16,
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

impl Gate {
    pub fn start(config: &LiveConfig, inner_port: u16) -> Result<Self, LiveError> {
        let acceptor = tokio_rustls::TlsAcceptor::from(Arc::new(tls_config(config)?));
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("vcr-gate")
            .enable_io()
            .build()
            .map_err(LiveError::io("starting the gate's runtime"))?;
        let listener = runtime
            .block_on(TcpListener::bind((config.host.as_str(), config.port)))
            .map_err(LiveError::io(format!(
                "listening on {}:{}",
                config.host, config.port
            )))?;
        let port = listener
            .local_addr()
            .map_err(LiveError::io("reading the gate's port"))?
            .port();
        let token: Arc<str> = config.token.as_str().into();
        runtime.spawn(async move {
            while let Ok((stream, _)) = listener.accept().await {
                let (acceptor, token) = (acceptor.clone(), token.clone());
                tokio::spawn(async move {
                    // A failed or refused client only loses its own connection.
                    let _ = serve(acceptor, stream, &token, inner_port).await;
                });
            }
        });
        Ok(Self { runtime, port })
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    pub fn stop(self) {
        self.runtime.shutdown_background();
    }
}

async fn serve(
    acceptor: tokio_rustls::TlsAcceptor,
    stream: TcpStream,
    token: &str,
    inner_port: u16,
) -> std::io::Result<()> {
    let mut tls = acceptor.accept(stream).await?;
    let mut head = Vec::with_capacity(1024);
    let mut buf = [0u8; 2048];
    let end = loop {
        let n = tls.read(&mut buf).await?;
        if n == 0 {
            return Ok(());
        }
        head.extend_from_slice(&buf[..n]);
        if let Some(i) = head.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        if head.len() > MAX_HEAD {
            tls.write_all(
                b"HTTP/1.1 431 Request Header Fields Too Large\r\nConnection: close\r\n\r\n",
            )
            .await?;
            return Ok(());
        }
    };
    if !authorized(&head[..end], token) {
        tls.write_all(
            b"HTTP/1.1 401 Unauthorized\r\nContent-Length: 0\r\nConnection: close\r\n\r\n",
        )
        .await?;
        return tls.shutdown().await;
    }
    let mut inner = TcpStream::connect(("127.0.0.1", inner_port)).await?;
    inner.write_all(&head).await?;
    tokio::io::copy_bidirectional(&mut tls, &mut inner).await?;
    Ok(())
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
}
