//! The rendered predictive display as an image channel, for viewers without a 3D panel: a
//! `vcr-view` thread renders the latest recorded state (predicted robot solid, real robot
//! ghost, bricks) a few times a second and hands the PNG to the recorder. It only ever reads
//! the newest state, so a slow renderer costs frames, never the control loop anything.

use std::sync::Arc;
use std::time::{Duration, Instant};

use kinematics::Robot;

use control::records::{Latest, Record, RecordSender};

/// A running view thread.
#[derive(Debug)]
pub struct LiveView {
    stop: Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl LiveView {
    pub fn start(
        robot: Robot,
        rate_hz: f64,
        latest: Latest,
        record: RecordSender,
    ) -> Result<Self, crate::LiveError> {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let thread = {
            let stop = stop.clone();
            std::thread::Builder::new()
                .name("vcr-view".into())
                .spawn(move || view_loop(&robot, rate_hz, &latest, &record, &stop))
                .map_err(crate::LiveError::io("starting the view thread"))?
        };
        Ok(Self { stop, thread })
    }

    pub fn stop(self) {
        self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        let _ = self.thread.join();
    }
}

fn warn(text: &str) {
    use std::io::Write as _;
    let _ = writeln!(std::io::stderr().lock(), "warning: {text}");
}

fn view_loop(
    robot: &Robot,
    rate_hz: f64,
    latest: &Latest,
    record: &RecordSender,
    stop: &std::sync::atomic::AtomicBool,
) {
    let meshes = match assets::Meshes::load(None) {
        Ok(m) => m,
        Err(e) => return warn(&format!("predictive display image: {e:#}; no images")),
    };
    let mut renderer = match render::Renderer::new(|n| meshes.get(n).cloned()) {
        Ok(r) => r,
        Err(e) => return warn(&format!("predictive display image: {e}; no images")),
    };
    let period = Duration::from_secs_f64(1.0 / rate_hz);
    let mut next = Instant::now();
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        let now = Instant::now();
        if now < next {
            std::thread::sleep((next - now).min(Duration::from_millis(50)));
            continue;
        }
        next += period;
        let Some(state) = latest.lock().ok().and_then(|mut s| s.take()) else {
            continue;
        };
        let Some(q) = state.predicted_q.or(state.virtual_q) else {
            continue;
        };
        let spec = render::FrameSpec {
            width: 640,
            height: 360,
            msaa_samples: 4,
            camera: render::CameraName::Operator,
            joints_rad: robot.chain_angles(&q),
            opening_rad: q.opening_rad,
            ghost: state
                .real_q
                .map(|g| (robot.chain_angles(&g), g.opening_rad)),
            bricks: state.bricks[..usize::from(state.brick_count)].to_vec(),
        };
        let png = render::render_frame(&mut renderer, robot, &spec)
            .map_err(|e| e.to_string())
            .and_then(|i| i.to_png().map_err(|e| e.to_string()));
        match png {
            Ok(png) => record.send(Record::Image {
                t_us: state.t_us,
                png,
            }),
            Err(e) => {
                warn(&format!("predictive display image: {e}; no more images"));
                return;
            }
        }
    }
}
