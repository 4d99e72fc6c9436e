//! The fleet over mutual TLS: a certificate authority made for the test (rcgen), a router
//! that listens on `tls/` and asks every end for a certificate it signed, and a machine and a
//! station that show theirs. A station is driven through it; an end without a certificate is
//! never let in, and says so.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use fleet::{MachineAnnouncement, MachineName, StationName};
use fleet_zenoh::{
    Connecting, MachineEnd, OpenSession as _, StationEnd, ZenohMode, ZenohSettings, ZenohTls,
};
use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
use wire::auth::{Direction, Key, LinkAuth};
use wire::protocol::{Message, Telemetry};
use wire::transport::Transport;

/// The authority's certificate, and one end's certificate and key, as files in `dir`.
struct Pki {
    ca: PathBuf,
    dir: PathBuf,
    issuer: CertifiedIssuer<'static, KeyPair>,
}

impl Pki {
    fn new(dir: &Path) -> Self {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        let issuer = CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap();
        let ca = dir.join("ca.pem");
        std::fs::write(&ca, issuer.pem()).unwrap();
        Self {
            ca,
            dir: dir.to_owned(),
            issuer,
        }
    }

    fn tls(&self, name: &str) -> ZenohTls {
        let key = KeyPair::generate().unwrap();
        let cert = CertificateParams::new(vec!["localhost".to_owned()])
            .unwrap()
            .signed_by(&key, &self.issuer)
            .unwrap();
        let (c, k) = (
            self.dir.join(format!("{name}.pem")),
            self.dir.join(format!("{name}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        ZenohTls {
            root_ca: self.ca.clone(),
            certificate: Some(c),
            private_key: Some(k),
            mutual: true,
        }
    }
}

fn now_us() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_micros() as u64
}

fn client(port: u16, tls: ZenohTls) -> ZenohSettings {
    ZenohSettings {
        mode: ZenohMode::Client,
        connect: vec![format!("tls/localhost:{port}")],
        tls: Some(tls),
        ..ZenohSettings::default()
    }
}

#[test]
fn a_machine_is_driven_through_a_mutual_tls_router_and_an_end_without_a_certificate_is_not_let_in()
{
    let dir = std::env::temp_dir().join(format!("vcr-fleet-tls-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let pki = Pki::new(&dir);
    let port = vcr_tests::free_tcp_port();
    let _router = ZenohSettings {
        mode: ZenohMode::Router,
        listen: vec![format!("tls/localhost:{port}")],
        tls: Some(pki.tls("router")),
        ..ZenohSettings::default()
    }
    .open()
    .unwrap();

    let name = MachineName::new("site-a/exc-3").unwrap();
    let key = Key::generate().unwrap();
    let announcement = MachineAnnouncement::starting(name.clone(), "test", "0");
    let station = StationName::new("centre-1").unwrap();
    let machine_auth = LinkAuth::new(&key, Direction::Downlink, now_us()).unwrap();
    let mut machine = MachineEnd::open(
        client(port, pki.tls("machine")).open().unwrap(),
        announcement,
        vec![(station.clone(), machine_auth)],
        Duration::from_secs(5),
    )
    .unwrap();
    let auth = LinkAuth::new(&key, Direction::Uplink, now_us()).unwrap();
    let mut s = StationEnd::open(
        client(port, pki.tls("station")).open().unwrap(),
        name.clone(),
        station.clone(),
        auth,
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut heard = false;
    while !heard {
        assert!(Instant::now() < deadline, "nothing through the TLS router");
        s.send(&Message::Heartbeat(Default::default())).unwrap();
        machine
            .send(&Message::Telemetry(Telemetry::default()))
            .unwrap();
        while machine.recv(Duration::from_millis(10)).unwrap().is_some() {}
        heard = matches!(
            s.recv(Duration::from_millis(10)).unwrap(),
            Some(Message::Telemetry(_))
        );
    }

    // An end that trusts the authority but shows no certificate of its own: the router's
    // mutual TLS refuses it, and its link says it reached no router.
    let anonymous = client(
        port,
        ZenohTls {
            root_ca: pki.ca.clone(),
            ..ZenohTls::default()
        },
    );
    assert!(anonymous.open().is_err());
    let auth = LinkAuth::new(&key, Direction::Uplink, now_us()).unwrap();
    let (n, st) = (name.clone(), station.clone());
    let mut end = Connecting::open(&anonymous, move |session| {
        StationEnd::open(session, n, st, auth)
    })
    .unwrap();
    assert_eq!(end.recv(Duration::from_millis(50)).unwrap(), None);
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let said = end.standing().unwrap();
        if said.contains("no router reached yet") && !said.ends_with("connecting") {
            break;
        }
        assert!(Instant::now() < deadline, "{said}");
        std::thread::sleep(Duration::from_millis(50));
    }
}
