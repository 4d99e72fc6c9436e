//! The node on DDS: one `vcrd` node per machine in its namespace, a publishing thread fed by a
//! record [`Tap`] (it never blocks the control thread: a full queue drops and counts), and an
//! input thread that waits on its subscriptions and hands operator input to the control
//! thread the way every other input does.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use control::operator::OperatorInput;
use control::records::{Record, Tap, next_record};
use kinematics::Robot;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Context, ContextOptions, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, Subscription,
};
use serde::Serialize;

use crate::msg::{BoolMsg, DiagnosticArray, JointState, Joy, RosType, StringMsg, TfMessage, Twist};
use crate::state::{Machine, RecordedHealth, StateMessages};
use crate::{Ros2Config, Ros2Error};

/// What the node did, for the run summary.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Ros2Stats {
    pub namespace: String,
    pub domain_id: u16,
    /// Messages published, and publishes DDS refused (a full reliable window).
    pub published: u64,
    pub publish_failures: u64,
    /// Records the publishing thread's queue refused.
    pub dropped: u64,
    /// Operator input messages taken, and those a full input queue refused (invalid values
    /// are refused and counted by safety, as for every input: `bad_inputs` in the summary).
    pub inputs: u64,
    pub inputs_dropped: u64,
}

/// Where the node's operator input goes (the daemon's input queue), and what it reads.
#[derive(Clone, Debug)]
pub struct RosInput {
    pub queue: control::operator::InputQueue,
    /// Twist and Joy drive the machine (`input.kind = "ros2"`); otherwise only the e-stop
    /// topic is subscribed to.
    pub drive: bool,
}

/// The running node.
#[derive(Debug)]
pub struct Ros2Node {
    tap: Tap,
    quit: Arc<AtomicBool>,
    publisher: Option<JoinHandle<()>>,
    input: Option<JoinHandle<()>>,
    stats: Arc<Mutex<Ros2Stats>>,
}

fn qos(depth: usize, durability: Durability) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Fail)
        .durability(durability)
        .history(History::KeepLast { depth })
}

/// ROS 2's default QoS (reliable, volatile, keep last 10), which `ros2 topic echo`, rviz2 and
/// `robot_state_publisher` match; `/tf` keeps 100 as tf2 does.
const STATE_QOS: (usize, Durability) = (10, Durability::Volatile);
const TF_QOS: (usize, Durability) = (100, Durability::Volatile);
/// `robot_description` is latched: a late subscriber still gets it.
const DESCRIPTION_QOS: (usize, Durability) = (1, Durability::TransientLocal);
/// Read latched topics deep enough for every static publisher's message on `/tf_static`.
const LATCHED_QOS: (usize, Durability) = (100, Durability::TransientLocal);

struct Publishers {
    joint_states: Vec<(Machine, Publisher<JointState>)>,
    tf: Publisher<TfMessage>,
    diagnostics: Publisher<DiagnosticArray>,
    /// Kept for the latched sample: late subscribers get it from this writer.
    description: Publisher<StringMsg>,
}

impl Publishers {
    /// The writers under namespace `ns`, and `/tf` and `/diagnostics` at the root.
    fn create(node: &mut Node, ns: &str, domain: u16) -> Result<Self, Ros2Error> {
        let joint_states = Machine::ALL
            .into_iter()
            .map(|m| {
                Ok((
                    m,
                    publisher(node, &name(ns, m.joint_states_topic())?, STATE_QOS, domain)?,
                ))
            })
            .collect::<Result<Vec<_>, Ros2Error>>()?;
        let description: Publisher<StringMsg> = publisher(
            node,
            &name(ns, "robot_description")?,
            DESCRIPTION_QOS,
            domain,
        )?;
        Ok(Self {
            joint_states,
            tf: publisher(node, &name("/", "tf")?, TF_QOS, domain)?,
            diagnostics: publisher(node, &name("/", "diagnostics")?, STATE_QOS, domain)?,
            description,
        })
    }
}

/// The e-stop topic, always; Twist and Joy only where they drive the machine.
struct Subscriptions {
    estop: Subscription<BoolMsg>,
    drive: Option<(Subscription<Twist>, Subscription<Joy>)>,
}

impl Subscriptions {
    fn create(node: &mut Node, ns: &str, domain: u16, drive: bool) -> Result<Self, Ros2Error> {
        Ok(Self {
            estop: subscription(node, &name(ns, "estop")?, domain)?,
            drive: if drive {
                Some((
                    subscription(node, &name(ns, "cmd_vel")?, domain)?,
                    subscription(node, &name(ns, "joy")?, domain)?,
                ))
            } else {
                None
            },
        })
    }
}

/// A topic name under a namespace; `topic` may hold slashes (`virtual/joint_states`).
pub(crate) fn name(ns: &str, topic: &str) -> Result<Name, Ros2Error> {
    let full = format!("{}/{topic}", ns.trim_end_matches('/'));
    let (ns, base) = full.rsplit_once('/').unwrap_or(("/", &full));
    Name::new(if ns.is_empty() { "/" } else { ns }, base).map_err(|e| Ros2Error::Name {
        name: full.clone(),
        why: format!("{e:?}"),
    })
}

/// Joins `domain` as the node `name` in the namespace `ns`.
pub(crate) fn join(domain: u16, ns: &str, name: &str) -> Result<(Context, Node), Ros2Error> {
    let context =
        Context::with_options(ContextOptions::new().domain_id(domain)).map_err(dds(domain))?;
    let node = context
        .new_node(
            NodeName::new(ns, name).map_err(|e| Ros2Error::Name {
                name: format!("{ns}/{name}"),
                why: format!("{e:?}"),
            })?,
            NodeOptions::new().enable_rosout(false),
        )
        .map_err(|e| Ros2Error::Dds {
            domain,
            why: format!("{e:?}"),
        })?;
    Ok((context, node))
}

pub(crate) fn dds(domain: u16) -> impl Fn(ros2_client::CreateError) -> Ros2Error {
    move |e| Ros2Error::Dds {
        domain,
        why: e.to_string(),
    }
}

fn publisher<M: RosType>(
    node: &mut Node,
    name: &Name,
    (depth, durability): (usize, Durability),
    domain: u16,
) -> Result<Publisher<M>, Ros2Error> {
    let q = qos(depth, durability);
    let topic = node
        .create_topic(name, M::type_name(), &q)
        .map_err(dds(domain))?;
    node.create_publisher(&topic, Some(q)).map_err(dds(domain))
}

pub(crate) fn subscription<M: RosType + 'static>(
    node: &mut Node,
    name: &Name,
    domain: u16,
) -> Result<Subscription<M>, Ros2Error> {
    // Best effort: a reliable reader refuses best-effort writers, while
    // a best-effort reader matches writers of both kinds.
    let q = QosProfile::subscription_default().history(History::KeepLast { depth: 10 });
    subscribe(node, name, domain, q)
}

/// A subscription to a latched topic (`/tf_static`, `robot_description`): reliable and
/// transient-local, so that what was published before it joined still reaches it.
pub(crate) fn latched_subscription<M: RosType + 'static>(
    node: &mut Node,
    name: &Name,
    domain: u16,
) -> Result<Subscription<M>, Ros2Error> {
    let (depth, durability) = LATCHED_QOS;
    subscribe(node, name, domain, qos(depth, durability))
}

fn subscribe<M: RosType + 'static>(
    node: &mut Node,
    name: &Name,
    domain: u16,
    q: QosProfile,
) -> Result<Subscription<M>, Ros2Error> {
    let topic = node
        .create_topic(name, M::type_name(), &q)
        .map_err(dds(domain))?;
    node.create_subscription(&topic, Some(q))
        .map_err(dds(domain))
}

impl Ros2Node {
    /// Joins the domain as `/<namespace>/vcrd`, publishes the robot description and starts the
    /// publishing thread and the input thread.
    pub fn start(
        config: &Ros2Config,
        robot: &Robot,
        urdf: String,
        epoch_ns: u64,
        input: RosInput,
        recorder: Option<Arc<AtomicU64>>,
    ) -> Result<Self, Ros2Error> {
        let ns_name = config.namespace_for(&robot.description().name);
        let ns = format!("/{ns_name}");
        let domain = config.domain_id;
        let (context, mut node) = join(domain, &ns, "vcrd")?;
        let pubs = Publishers::create(&mut node, &ns, domain)?;
        let stats = Arc::new(Mutex::new(Ros2Stats {
            namespace: ns_name.clone(),
            domain_id: domain,
            ..Ros2Stats::default()
        }));
        if pubs.description.publish(StringMsg { data: urdf }).is_err() {
            bump(&stats, |s| s.publish_failures += 1);
        } else {
            bump(&stats, |s| s.published += 1);
        }
        let subs = Subscriptions::create(&mut node, &ns, domain, input.drive)?;

        let (tap, records) = Tap::channel(config.queue_len, config.rate_hz);
        let quit = Arc::new(AtomicBool::new(false));
        let messages = StateMessages::new(robot.clone(), &ns_name, epoch_ns);
        let publisher = {
            let (quit, stats, dropped) = (quit.clone(), stats.clone(), tap.drop_counter());
            std::thread::Builder::new()
                .name("vcr-ros2".into())
                .spawn(move || {
                    // The node and its context live as long as this thread publishes.
                    let _node = node;
                    let _context = context;
                    publish_loop(
                        &records,
                        &pubs,
                        &messages,
                        &quit,
                        &stats,
                        &dropped,
                        recorder.as_deref(),
                    );
                })?
        };
        let input = {
            let (quit, stats, joy) = (quit.clone(), stats.clone(), config.joy.clone());
            std::thread::Builder::new()
                .name("vcr-ros2-input".into())
                .spawn(move || input_loop(subs, &input, &joy, &quit, &stats))?
        };
        Ok(Self {
            tap,
            quit,
            publisher: Some(publisher),
            input: Some(input),
            stats,
        })
    }

    /// The tap to give the record sender, so that the node sees the daemon's state.
    pub fn tap(&self) -> Tap {
        self.tap.clone()
    }

    /// Stops both threads and leaves the domain.
    pub fn stop(mut self) -> Ros2Stats {
        self.quit.store(true, Ordering::SeqCst);
        for t in [self.publisher.take(), self.input.take()]
            .into_iter()
            .flatten()
        {
            let _ = t.join();
        }
        let mut s = self.stats.lock().map(|s| s.clone()).unwrap_or_default();
        s.dropped = self.tap.drop_counter().load(Ordering::Relaxed);
        s
    }
}

fn bump(stats: &Mutex<Ros2Stats>, f: impl FnOnce(&mut Ros2Stats)) {
    if let Ok(mut s) = stats.lock() {
        f(&mut s);
    }
}

fn count<M>(stats: &Mutex<Ros2Stats>, r: Result<(), ros2_client::WriteError<M>>) {
    bump(stats, |s| match r {
        Ok(()) => s.published += 1,
        Err(_) => s.publish_failures += 1,
    });
}

fn publish_loop(
    records: &Receiver<Record>,
    pubs: &Publishers,
    messages: &StateMessages,
    quit: &AtomicBool,
    stats: &Mutex<Ros2Stats>,
    dropped: &AtomicU64,
    recorder: Option<&AtomicU64>,
) {
    let mut health = RecordedHealth {
        recorder_enabled: recorder.is_some(),
        ..RecordedHealth::default()
    };
    let clock = std::time::Instant::now();
    let mut next_diagnostics = Duration::ZERO;
    while !quit.load(Ordering::Relaxed) {
        let Ok(record) = next_record(records) else {
            break;
        };
        match record {
            Some(Record::Tick(t)) => {
                health.tick = Some(t);
                let mut tf = Vec::with_capacity(40);
                for (which, p) in &pubs.joint_states {
                    if let Some(q) = which.of(&t) {
                        count(stats, p.publish(messages.joint_state(&q, t.t_us)));
                        tf.extend(messages.transforms(*which, &q, t.t_us));
                    }
                }
                if !tf.is_empty() {
                    count(stats, pubs.tf.publish(TfMessage { transforms: tf }));
                }
            }
            Some(Record::Link { stats: l, .. }) => health.link = Some(l),
            Some(Record::Loop {
                late_p99_us,
                commands_dropped,
                ..
            }) => {
                health.late_p99_us = late_p99_us;
                health.commands_dropped = commands_dropped;
            }
            Some(_) | None => {}
        }
        if clock.elapsed() >= next_diagnostics {
            next_diagnostics = clock.elapsed() + Duration::from_secs(1);
            health.recorder_dropped = recorder.map_or(0, |d| d.load(Ordering::Relaxed));
            health.ros_dropped = dropped.load(Ordering::Relaxed);
            let stamp = messages.stamp(health.tick.map_or(0, |t| t.t_us));
            let array = health.diagnostics(messages.namespace(), stamp);
            count(stats, pubs.diagnostics.publish(array));
        }
    }
}

const TWIST: Token = Token(0);
const JOY: Token = Token(1);
const ESTOP: Token = Token(2);

fn input_loop(
    mut subs: Subscriptions,
    sink: &RosInput,
    joy: &control::operator::JoyMapping,
    quit: &AtomicBool,
    stats: &Mutex<Ros2Stats>,
) {
    let Ok(mut poll) = Poll::new() else {
        return;
    };
    let registry = poll.registry();
    let mut registered = registry.register(&mut subs.estop, ESTOP, Interest::READABLE);
    if let Some((twist, joy_sub)) = &mut subs.drive {
        registered = registered
            .and_then(|()| registry.register(twist, TWIST, Interest::READABLE))
            .and_then(|()| registry.register(joy_sub, JOY, Interest::READABLE));
    }
    if registered.is_err() {
        return;
    }
    let give = |i: Option<OperatorInput>| {
        bump(stats, |s| {
            s.inputs += 1;
            if let Some(i) = i
                && sink.queue.send(i).is_err()
            {
                s.inputs_dropped += 1;
            }
        });
    };
    wake_loop(&mut poll, quit, || {
        while let Ok(Some((e, _))) = subs.estop.take() {
            give(crate::input::from_estop(e.data));
        }
        if let Some((twist, joy_sub)) = &subs.drive {
            while let Ok(Some((t, _))) = twist.take() {
                give(Some(crate::input::from_twist(&t)));
            }
            while let Ok(Some((j, _))) = joy_sub.take() {
                give(Some(crate::input::from_joy(&j, joy)));
            }
        }
    });
}

/// Calls `take` each time `poll` wakes (or every 200 ms) until `quit`. Registrations are
/// edge-triggered: `take` must take everything waiting, whatever woke it.
pub(crate) fn wake_loop(poll: &mut Poll, quit: &AtomicBool, mut take: impl FnMut()) {
    let mut events = Events::with_capacity(8);
    while !quit.load(Ordering::Relaxed) {
        if poll
            .poll(&mut events, Some(Duration::from_millis(200)))
            .is_ok()
        {
            take();
        }
    }
}
