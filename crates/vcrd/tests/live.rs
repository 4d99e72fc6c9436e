//! The live server, exercised by a real WebSocket client speaking Foxglove's protocol: the
//! subprotocol handshake, channel advertisements, subscribing and receiving messages; and
//! operator input from the app's Joystick panel, accepted only when the config says so.

// Helpers outside #[test] functions: a failed setup should fail the test loudly.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod support;

use std::net::TcpStream;
use std::process::Command;
use std::time::{Duration, Instant};

use support::{Daemon, HANG_GUARD, one_at_a_time};

use foxglove::Decode as _;
use foxglove::messages::JointStates;
use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest as _;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// A 30-second simulated session with this configuration, recording nothing.
fn start_with_config(config: &std::path::Path, extra: &[&str]) -> Daemon {
    let mut args = vec![
        "run",
        "--sim",
        "--no-video",
        "--duration",
        "600",
        "--no-record",
        "--config",
    ];
    args.push(config.to_str().unwrap());
    args.extend_from_slice(extra);
    Daemon::start(&args)
}

/// A simulated session serving the live view on a free port, recording nothing, with `extra`
/// arguments.
fn live_session(extra: &[&str]) -> Daemon {
    let mut args = vec![
        "run",
        "--sim",
        "--duration",
        "600",
        "--no-record",
        "--live-port",
        "0",
    ];
    args.extend_from_slice(extra);
    Daemon::start(&args)
}

/// The port from the "live view: ws://127.0.0.1:PORT" line.
fn live_port(d: &Daemon) -> u16 {
    d.wait_for("live view line", |line| {
        line.strip_prefix("live view: ws://127.0.0.1:")?
            .split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    })
}

fn connect(port: u16) -> Ws {
    let mut req = format!("ws://127.0.0.1:{port}/")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (ws, resp) = tungstenite::connect(req).unwrap();
    assert_eq!(
        resp.headers()["sec-websocket-protocol"].to_str().unwrap(),
        "foxglove.sdk.v1"
    );
    if let MaybeTlsStream::Plain(s) = ws.get_ref() {
        s.set_read_timeout(Some(Duration::from_millis(200)))
            .unwrap();
    }
    ws
}

/// Reads until the server has said hello and advertised `wanted`: (serverInfo, topic → id).
fn handshake(ws: &mut Ws, wanted: &[&str]) -> (Value, std::collections::BTreeMap<String, u64>) {
    let mut info = Value::Null;
    let mut channels = std::collections::BTreeMap::new();
    let deadline = Instant::now() + HANG_GUARD;
    while Instant::now() < deadline
        && (info.is_null() || wanted.iter().any(|t| !channels.contains_key(*t)))
    {
        if let Ok(Message::Text(t)) = ws.read() {
            let v: Value = serde_json::from_str(&t).unwrap();
            match v["op"].as_str() {
                Some("serverInfo") => info = v,
                Some("advertise") => {
                    for c in v["channels"].as_array().unwrap() {
                        // Every advertised channel carries its schema.
                        assert!(!c["schemaName"].as_str().unwrap().is_empty());
                        assert!(!c["schema"].as_str().unwrap().is_empty());
                        channels.insert(
                            c["topic"].as_str().unwrap().to_owned(),
                            c["id"].as_u64().unwrap(),
                        );
                    }
                }
                _ => {}
            }
        }
    }
    assert!(!info.is_null(), "no serverInfo");
    for t in wanted {
        assert!(
            channels.contains_key(*t),
            "{t} not advertised: {channels:?}"
        );
    }
    (info, channels)
}

fn subscribe(ws: &mut Ws, subscription: u32, channel: u64) {
    let m =
        json!({"op": "subscribe", "subscriptions": [{"id": subscription, "channelId": channel}]});
    ws.send(Message::Text(m.to_string().into())).unwrap();
}

/// The next message on `subscription`, decoded (opcode 1, subscription id, log time, payload).
fn next_message<T: foxglove::Decode>(ws: &mut Ws, subscription: u32) -> Option<(u64, T)> {
    let deadline = Instant::now() + HANG_GUARD;
    while Instant::now() < deadline {
        if let Ok(Message::Binary(b)) = ws.read()
            && b.len() > 13
            && b[0] == 1
            && u32::from_le_bytes(b[1..5].try_into().unwrap()) == subscription
        {
            let t = u64::from_le_bytes(b[5..13].try_into().unwrap());
            return Some((t, T::decode(&b[13..]).ok()?));
        }
    }
    None
}

/// The site cameras on the live view: each camera's video and calibration are advertised,
/// and a subscriber gets H.264 pictures in the camera's optical frame.
#[test]
fn the_site_cameras_are_served_live_as_video_with_their_calibration() {
    let _one = one_at_a_time();
    let d = live_session(&[]);
    let mut ws = connect(live_port(&d));
    let (_, channels) = handshake(
        &mut ws,
        &[
            "/camera/site/video",
            "/camera/site/calibration",
            "/camera/cab/video",
        ],
    );
    subscribe(&mut ws, 5, channels["/camera/site/video"]);
    let (_, picture) = next_message::<foxglove::messages::CompressedVideo>(&mut ws, 5)
        .expect("a picture of the site camera");
    assert_eq!(picture.format, "h264");
    assert_eq!(picture.frame_id, "camera/site");
    assert!(!picture.data.is_empty());
    d.interrupt();
}

#[test]
fn the_sites_depth_and_registered_world_are_served_live() {
    let _one = one_at_a_time();
    let d = live_session(&["--no-video"]);
    let mut ws = connect(live_port(&d));
    let (_, channels) = handshake(
        &mut ws,
        &["/depth/points", "/world/objects", "/world/registration"],
    );
    subscribe(&mut ws, 6, channels["/depth/points"]);
    let (_, cloud) = next_message::<foxglove::messages::PointCloud>(&mut ws, 6)
        .expect("the site's depth as points");
    assert_eq!(
        (cloud.frame_id.as_str(), cloud.point_stride),
        ("real/base_link", 12)
    );
    assert!(cloud.data.len() >= 12 * 1000, "{} bytes", cloud.data.len());
    d.interrupt();
}

fn swing(m: &JointStates) -> f64 {
    m.joints
        .iter()
        .find(|j| j.name == "swing_joint")
        .and_then(|j| j.position)
        .unwrap()
}

#[test]
fn a_websocket_client_gets_the_advertised_channels_and_their_messages() {
    let _one = one_at_a_time();
    let d = live_session(&["--no-video"]);
    let port = live_port(&d);
    let mut ws = connect(port);
    let (info, channels) = handshake(
        &mut ws,
        &[
            "/tf",
            "/joint_states/predicted",
            "/scene/robot",
            "/link/command",
        ],
    );
    // Teleop is off unless the config makes Foxglove the operator input.
    let caps = info["capabilities"].as_array().unwrap();
    assert!(!caps.iter().any(|c| c == "clientPublish"), "{info}");
    subscribe(&mut ws, 7, channels["/joint_states/predicted"]);
    let mut times = Vec::new();
    for _ in 0..10 {
        let (t, m) = next_message::<JointStates>(&mut ws, 7).expect("joint states");
        // The URDF's joints, as ROS carries them.
        assert!(m.joints.iter().any(|j| j.name == "gripper_joint"), "{m:?}");
        times.push(t);
    }
    assert!(times.windows(2).all(|w| w[0] <= w[1]), "{times:?}");
    // About the recorded state rate (50 Hz): ten messages well within a second.
    let span_ms = (times[9] - times[0]) as f64 * 1e-6;
    assert!(span_ms < 1000.0, "{span_ms} ms");
}

#[test]
fn a_fleet_stations_live_view_is_named_after_its_machine() {
    let _one = one_at_a_time();
    // A station of the fleet whose router is not there: it runs, its link alarm on, and
    // serves the live view all the same.
    let dir = std::env::temp_dir().join(format!("vcrd-live-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("centre-1.key");
    std::fs::write(&key, "ab".repeat(32)).unwrap();
    let config = dir.join("vcrd.toml");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    std::fs::write(
        &config,
        format!(
            "[link]\ntransport = \"zenoh\"\nkey_file = \"{}\"\n[link.zenoh]\n\
             machine = \"site-a/exc-3\"\nstation = \"centre-1\"\nmode = \"client\"\n\
             connect = [\"tcp/127.0.0.1:{port}\"]\n[input]\nkind = \"foxglove\"\n",
            key.display()
        ),
    )
    .unwrap();
    let d = Daemon::start(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--no-window",
        "--no-record",
        "--live-port",
        "0",
        "--duration",
        "60",
    ]);
    let mut ws = connect(live_port(&d));
    let (info, _) = handshake(&mut ws, &[]);
    assert_eq!(
        info["name"],
        format!("vcrd {}: site-a/exc-3", env!("CARGO_PKG_VERSION")),
        "{info}"
    );
}

/// Publishes Joystick-panel messages (swing stick full over, deadman held), returning how far
/// the virtual robot swung meanwhile.
fn swing_under_joystick(config: &str, expect_publish: bool, enough: f64) -> f64 {
    let dir =
        std::env::temp_dir().join(format!("vcrd-live-{}-{expect_publish}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("hold.toml"),
        "[[step]]\nat_s = 0.0\nrates = [0.0, 0.0, 0.0, 0.0, 0.0]\ndeadman = false\n",
    )
    .unwrap();
    let path = dir.join("vcrd.toml");
    std::fs::write(&path, config.replace("DIR", dir.to_str().unwrap())).unwrap();
    let d = start_with_config(&path, &["--live-port", "0"]);
    let mut ws = connect(live_port(&d));
    let (info, channels) = handshake(&mut ws, &["/joint_states/virtual"]);
    let caps = info["capabilities"].as_array().unwrap();
    assert_eq!(
        caps.iter().any(|c| c == "clientPublish"),
        expect_publish,
        "{info}"
    );
    subscribe(&mut ws, 3, channels["/joint_states/virtual"]);
    // The virtual robot exists once the first telemetry has come back over the slow link.
    let (_, first) = next_message::<JointStates>(&mut ws, 3).expect("a virtual robot");
    let start_swing = swing(&first);
    let advertise = json!({"op": "advertise", "channels": [{
        "id": 1, "topic": "/joy", "encoding": "json", "schemaName": "sensor_msgs/Joy"}]});
    ws.send(Message::Text(advertise.to_string().into()))
        .unwrap();
    let joy_frame = |deadman: u8| {
        let joy = json!({"axes": [1.0, 0.0, 0.0, 0.0, 0.0], "buttons": [0, 0, 0, 0, deadman]});
        let mut frame = vec![1u8];
        frame.extend_from_slice(&1u32.to_le_bytes());
        frame.extend_from_slice(joy.to_string().as_bytes());
        frame
    };
    // As an operator does: the deadman pressed after the panel is live, not held from the
    // start (a deadman held through the start moves nothing).
    let (released, pressed) = (joy_frame(0), joy_frame(1));
    let press_at = Instant::now() + Duration::from_millis(300);
    // Publish at 50 Hz until the virtual robot has swung `enough`, or, when publishing is
    // refused, for 100 of its state messages (two seconds of the daemon's own clock).
    let mut moved: f64 = 0.0;
    let mut states = 0;
    let deadline = Instant::now() + HANG_GUARD;
    let mut next_publish = Instant::now();
    while Instant::now() < deadline && moved < enough && states < 100 {
        if Instant::now() >= next_publish {
            next_publish += Duration::from_millis(20);
            let frame = if Instant::now() < press_at {
                &released
            } else {
                &pressed
            };
            let _ = ws.send(Message::Binary(frame.clone().into()));
        }
        if let Ok(Message::Binary(b)) = ws.read()
            && b.len() > 13
            && b[0] == 1
            && let Ok(m) = JointStates::decode(&b[13..])
        {
            moved = moved.max((swing(&m) - start_swing).abs());
            if !expect_publish {
                states += 1;
            }
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    moved
}

#[test]
fn the_joystick_panel_drives_the_machine_only_when_the_config_allows_it() {
    let _one = one_at_a_time();
    let allowed = swing_under_joystick("[input]\nkind = \"foxglove\"\n", true, 0.25);
    // 0.3 rad/s at full deflection, ramped by the acceleration limit.
    assert!(allowed > 0.2, "swung {allowed} rad");
    // A script that holds still: whatever the client publishes is ignored.
    let refused = swing_under_joystick(
        "[input]\nkind = \"script\"\nscript = \"DIR/hold.toml\"\n",
        false,
        0.25,
    );
    assert!(refused < 1e-6, "swung {refused} rad without permission");
}

#[test]
fn a_recording_is_served_live_by_replay() {
    let _one = one_at_a_time();
    let dir = std::env::temp_dir().join(format!("vcrd-replay-live-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("r.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--sim",
            "--no-video",
            "--duration",
            "3",
            "--no-live",
            "--record",
        ])
        .arg(&file)
        .output()
        .unwrap();
    assert!(out.status.success());
    let d = Daemon::start(&[
        "replay",
        file.to_str().unwrap(),
        "--live",
        "--live-port",
        "0",
        "--speed",
        "2",
    ]);
    let mut ws = connect(live_port(&d));
    let (_, channels) = handshake(&mut ws, &["/tf", "/joint_states/truth", "/link/telemetry"]);
    subscribe(&mut ws, 1, channels["/joint_states/truth"]);
    let (_, m) = next_message::<JointStates>(&mut ws, 1).expect("replayed truth");
    assert!(m.joints.iter().any(|j| j.name == "swing_joint"), "{m:?}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A TLS client that trusts the test certificate (a self-signed one for localhost).
fn tls_client(port: u16) -> rustls::StreamOwned<rustls::ClientConnection, TcpStream> {
    use rustls::pki_types::pem::PemObject as _;
    let cert = rustls::pki_types::CertificateDer::from_pem_file(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/test-cert.pem"
    ))
    .unwrap();
    let mut roots = rustls::RootCertStore::empty();
    roots.add(cert).unwrap();
    #[allow(deprecated)]
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let name = "localhost".try_into().unwrap();
    let conn = rustls::ClientConnection::new(std::sync::Arc::new(config), name).unwrap();
    let tcp = TcpStream::connect(("127.0.0.1", port)).unwrap();
    tcp.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    rustls::StreamOwned::new(conn, tcp)
}

#[test]
fn clients_beyond_the_cap_and_oversized_or_flooding_frames_are_refused_and_counted() {
    let _one = one_at_a_time();
    let dir = std::env::temp_dir().join(format!("vcrd-caps-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vcrd.toml");
    std::fs::write(&config, "[live]\nport = 0\nmax_clients = 2\n").unwrap();
    let d = start_with_config(&config, &[]);
    let port = live_port(&d);
    let mut first = connect(port);
    let mut second = connect(port);
    handshake(&mut first, &[]);
    let (_, channels) = handshake(&mut second, &["/joint_states/virtual"]);
    // A third while two are connected: refused before any WebSocket.
    let mut req = format!("ws://127.0.0.1:{port}/")
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    match tungstenite::connect(req) {
        Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!("expected a 503, got {:?}", other.map(|_| ())),
    }
    // A frame of 100 KiB: the connection is closed.
    let _ = first.send(Message::Binary(vec![0u8; 100 * 1024].into()));
    let deadline = Instant::now() + HANG_GUARD;
    loop {
        match first.read() {
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(_) | Ok(Message::Close(_)) => break,
            Ok(_) => {}
        }
        assert!(
            Instant::now() < deadline,
            "the oversized sender stayed connected"
        );
    }
    // A flood of small frames: slowed to the rate, not dropped, the connection kept.
    let flood = json!({"op": "unsubscribe", "subscriptionIds": []}).to_string();
    for _ in 0..400 {
        second.send(Message::Text(flood.clone().into())).unwrap();
    }
    // Then a subscription: its first message means the gate has passed everything before it.
    subscribe(&mut second, 9, channels["/joint_states/virtual"]);
    assert!(
        next_message::<JointStates>(&mut second, 9).is_some(),
        "the flooder was cut off"
    );
    let v = d.interrupt();
    let live = &v["live"];
    assert!(live["clients_refused"].as_u64().unwrap() >= 1, "{live}");
    assert_eq!(live["frames_too_large"], 1, "{live}");
    assert!(live["frames_throttled"].as_u64().unwrap() > 0, "{live}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn beyond_loopback_clients_need_tls_and_the_token() {
    let _one = one_at_a_time();
    let fixtures = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");
    let dir = std::env::temp_dir().join(format!("vcrd-gate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config = dir.join("vcrd.toml");
    // Without TLS and a token, listening on every interface is refused at start.
    std::fs::write(&config, "[live]\nhost = \"0.0.0.0\"\nport = 0\n").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_vcrd"))
        .args([
            "run",
            "--sim",
            "--no-video",
            "--duration",
            "1",
            "--no-record",
            "--config",
        ])
        .arg(&config)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("beyond loopback") && err.contains("live.token"),
        "{err}"
    );

    std::fs::write(
        &config,
        format!(
            "[live]\nhost = \"0.0.0.0\"\nport = 0\ntls_cert = \"{fixtures}/test-cert.pem\"\n\
             tls_key = \"{fixtures}/test-key.pem\"\ntoken = \"correct-horse-battery\"\n"
        ),
    )
    .unwrap();
    let d = start_with_config(&config, &[]);
    let port: u16 = d.wait_for("live view line", |line| {
        line.strip_prefix("live view: wss://0.0.0.0:")?
            .split(' ')
            .next()?
            .parse()
            .ok()
    });
    let request = |token: &str| {
        let mut req = format!("wss://localhost:{port}/?token={token}")
            .into_client_request()
            .unwrap();
        req.headers_mut()
            .insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
        req
    };
    // The wrong token: 401, no WebSocket; and each further try from here is answered later
    // (the first at once, then after 0.25 s, 0.5 s, ...).
    let mut answered_after = Vec::new();
    for _ in 0..3 {
        let asked = Instant::now();
        match tungstenite::client(request("wrong-horse-battery"), tls_client(port)) {
            Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
                assert_eq!(r.status(), 401);
            }
            other => panic!("expected a 401, got {:?}", other.map(|_| ())),
        }
        answered_after.push(asked.elapsed());
    }
    // Lower bounds only: the gate waits at least this long, however fast the machine.
    assert!(
        answered_after[1] >= Duration::from_millis(250),
        "{answered_after:?}"
    );
    assert!(
        answered_after[2] >= Duration::from_millis(500),
        "{answered_after:?}"
    );
    // The right one: the Foxglove server behind the gate answers.
    let (mut ws, _) = tungstenite::client(request("correct-horse-battery"), tls_client(port))
        .unwrap_or_else(|e| panic!("{e}"));
    let deadline = Instant::now() + HANG_GUARD;
    let mut hello = None;
    while hello.is_none() && Instant::now() < deadline {
        if let Ok(Message::Text(t)) = ws.read() {
            let v: Value = serde_json::from_str(&t).unwrap();
            if v["op"] == "serverInfo" {
                hello = Some(v);
            }
        }
    }
    assert!(hello.is_some(), "no serverInfo through the gate");
    let _ = std::fs::remove_dir_all(&dir);
}
