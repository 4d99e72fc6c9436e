//! A camera's stream across the fleet. On the machine, the socket the camera sends to (its
//! SDP's address and port): each datagram goes out on the camera's pictures key as it came
//! (SRTP stays SRTP: the relay holds no key), and what the stations' receivers send back
//! (RTCP, repair requests) goes to the camera's own address. On a station, the same the other
//! way round: pictures go to the local receiver's socket, its feedback out to the machine.
//!
//! Pictures go at Zenoh's `DataLow` priority and feedback at `Data`, both with congestion
//! control `Drop`, so that Zenoh sends the link's frames (at `RealTime`, blocking) first.
//! Routers send a camera's pictures across the WAN only while some station subscribes to
//! them, and a station subscribes only while its gate says so: that is what keeps a full
//! uplink's queue off the telemetry (`fleet::picture_gate`).

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use fleet::{MachineName, keys};
use zenoh::Wait as _;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};

use crate::settings::{SessionError, zerr};

/// How often the relay's thread looks at its stop flag between datagrams.
const POLL: Duration = Duration::from_millis(100);
/// The largest datagram relayed (RTP over UDP stays under the path's MTU; this is UDP's own).
const MAX_DATAGRAM: usize = 65_536;

/// One camera's relay between a local socket and the fleet, running until dropped.
pub struct CameraRelay {
    camera: String,
    _thread: crate::RelayThread,
}

/// Asked by a station's relay between datagrams (every 100 ms at least): whether to take the
/// pictures now. While it says no, the relay's subscriber is undeclared, and the routers stop
/// sending the pictures across the WAN.
pub type PictureTaking = Box<dyn FnMut() -> bool + Send>;

impl std::fmt::Debug for CameraRelay {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CameraRelay")
            .field("camera", &self.camera)
            .finish_non_exhaustive()
    }
}

/// Where samples from the fleet are sent on.
#[derive(Clone)]
enum LocalPeer {
    /// The camera: wherever its latest datagram came from.
    LastSender(Arc<Mutex<Option<SocketAddr>>>),
    /// The station's receiver.
    Fixed(SocketAddr),
}

impl LocalPeer {
    fn address(&self) -> Option<SocketAddr> {
        match self {
            Self::LastSender(a) => *a.lock().unwrap_or_else(std::sync::PoisonError::into_inner),
            Self::Fixed(a) => Some(*a),
        }
    }
}

/// One direction's key expressions and the priority of what this end publishes.
struct Route {
    publish_on: String,
    priority: Priority,
    take_from: String,
}

impl CameraRelay {
    /// The machine's end for `camera` of `machine`: `socket` is bound where the camera sends.
    pub fn machine(
        session: &zenoh::Session,
        machine: &MachineName,
        camera: &str,
        socket: UdpSocket,
    ) -> Result<Self, SessionError> {
        let route = Route {
            publish_on: keys::pictures(machine, camera),
            priority: Priority::DataLow,
            take_from: keys::picture_feedback(machine, camera),
        };
        let peer = LocalPeer::LastSender(Arc::new(Mutex::new(None)));
        Self::start(session, camera, socket, route, (peer, None))
    }

    /// A station's end for `camera` of `machine`, delivering its pictures to the receiver at
    /// `receiver` (on this host) and sending what the receiver answers back to the machine;
    /// taking the pictures only while `gate` says so.
    pub fn station(
        session: &zenoh::Session,
        machine: &MachineName,
        camera: &str,
        receiver: SocketAddr,
        gate: PictureTaking,
    ) -> Result<Self, SessionError> {
        let route = Route {
            publish_on: keys::picture_feedback(machine, camera),
            priority: Priority::Data,
            take_from: keys::pictures(machine, camera),
        };
        Self::toward(session, camera, route, receiver, gate)
    }

    /// A station's end of the site's depth from `machine`, which the machine seals to its
    /// holder `station`: delivered to the world's receiver at `receiver`, while `gate` says so.
    pub fn depth(
        session: &zenoh::Session,
        machine: &MachineName,
        station: &fleet::StationName,
        receiver: SocketAddr,
        gate: PictureTaking,
    ) -> Result<Self, SessionError> {
        let route = Route {
            publish_on: keys::depth_feedback(machine, station),
            priority: Priority::Data,
            take_from: keys::depth(machine, station),
        };
        Self::toward(session, "depth", route, receiver, gate)
    }

    /// A station's end: what comes on `route` delivered to `receiver` from a loopback socket
    /// of its own, what the receiver answers published back.
    fn toward(
        session: &zenoh::Session,
        name: &str,
        route: Route,
        receiver: SocketAddr,
        gate: PictureTaking,
    ) -> Result<Self, SessionError> {
        let local: SocketAddr = if receiver.is_ipv6() {
            (std::net::Ipv6Addr::LOCALHOST, 0).into()
        } else {
            (std::net::Ipv4Addr::LOCALHOST, 0).into()
        };
        let socket = UdpSocket::bind(local).map_err(zerr)?;
        let peer = LocalPeer::Fixed(receiver);
        Self::start(session, name, socket, route, (peer, Some(gate)))
    }

    fn start(
        session: &zenoh::Session,
        camera: &str,
        socket: UdpSocket,
        route: Route,
        (peer, gate): (LocalPeer, Option<PictureTaking>),
    ) -> Result<Self, SessionError> {
        fleet::name::check_camera(camera).map_err(zerr)?;
        socket.set_read_timeout(Some(POLL)).map_err(zerr)?;
        let publisher = session
            .declare_publisher(route.publish_on)
            .priority(route.priority)
            .express(false)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(zerr)?;
        let from_fleet = FromFleet {
            session: session.clone(),
            key: route.take_from,
            socket: socket.try_clone().map_err(zerr)?,
            peer: peer.clone(),
        };
        // The machine's end takes feedback all along; a station's once its gate first says so.
        let subscriber = match gate {
            None => Some(from_fleet.subscribe().map_err(zerr)?),
            Some(_) => None,
        };
        let forward = Forward {
            socket,
            publisher,
            peer,
            from_fleet,
            subscriber,
            gate,
        };
        let thread = crate::RelayThread::spawn(format!("vcr-relay-{camera}"), move |stop| {
            forward.run(stop);
        })
        .map_err(zerr)?;
        Ok(Self {
            camera: camera.to_owned(),
            _thread: thread,
        })
    }
}

/// What comes from the fleet, sent on to the local peer: the subscriber's making.
struct FromFleet {
    session: zenoh::Session,
    key: String,
    socket: UdpSocket,
    peer: LocalPeer,
}

impl FromFleet {
    fn subscribe(&self) -> zenoh::Result<Subscriber<()>> {
        let (socket, peer) = (self.socket.try_clone()?, self.peer.clone());
        self.session
            .declare_subscriber(self.key.clone())
            .callback(move |sample| {
                // Feedback before the camera's first packet has nowhere to go yet; a failed
                // send is a lost datagram, as on the wire.
                if let Some(to) = peer.address() {
                    let _ = socket.send_to(&sample.payload().to_bytes(), to);
                }
            })
            .wait()
    }
}

/// The relay's thread: the local socket's datagrams published on the fleet, and the
/// subscriber to what comes from it declared while the gate (where there is one) says so.
struct Forward {
    socket: UdpSocket,
    publisher: Publisher<'static>,
    peer: LocalPeer,
    from_fleet: FromFleet,
    subscriber: Option<Subscriber<()>>,
    gate: Option<PictureTaking>,
}

impl Forward {
    fn run(mut self, stop: &AtomicBool) {
        let mut buf = vec![0u8; MAX_DATAGRAM];
        while !stop.load(Ordering::Relaxed) {
            self.follow_gate();
            let Ok((n, from)) = self.socket.recv_from(&mut buf) else {
                // A timeout (the stop flag's poll), or an ICMP error a peer's closed port
                // left on the socket: neither ends the relay.
                continue;
            };
            if let LocalPeer::LastSender(last) = &self.peer {
                *last
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner) = Some(from);
            }
            // Congestion control `Drop`: a put the queue has no room for is a picture lost.
            let _ = self.publisher.put(buf[..n].to_vec()).wait();
        }
    }

    /// Declares or undeclares the subscriber as the gate says (a failed declaration is tried
    /// again next time).
    fn follow_gate(&mut self) {
        let Some(gate) = self.gate.as_mut() else {
            return;
        };
        match (gate(), self.subscriber.is_some()) {
            (true, false) => self.subscriber = self.from_fleet.subscribe().ok(),
            (false, true) => self.subscriber = None,
            _ => {}
        }
    }
}
