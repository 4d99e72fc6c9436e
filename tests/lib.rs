//! Integration tests live in `tests/tests/`; this library holds what they and the crates'
//! tests share: comparing a frame with its reference image by NVIDIA FLIP, whether the
//! machine can render at all, whether ffmpeg is there, and waiting for a peer to listen.

/// Whether a Vulkan driver is installed (Mesa's lavapipe renders in software), for the tests
/// that draw. Without one a test says so and skips, as the tests do for every other program
/// they need; `VCR_REQUIRE_CLIENTS=1` (set by CI) makes it a failure.
pub fn graphics() -> bool {
    let listed = |dir: &str| {
        std::fs::read_dir(dir).is_ok_and(|d| {
            d.filter_map(Result::ok)
                .any(|e| e.path().extension().is_some_and(|x| x == "json"))
        })
    };
    let found = std::env::var_os("VK_ICD_FILENAMES").is_some()
        || std::env::var_os("VK_DRIVER_FILES").is_some()
        || [
            "/usr/share/vulkan/icd.d",
            "/etc/vulkan/icd.d",
            "/usr/local/share/vulkan/icd.d",
        ]
        .into_iter()
        .any(listed);
    if found {
        return true;
    }
    assert!(
        std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
        "a Vulkan driver is required (VCR_REQUIRE_CLIENTS is set): apt-get install mesa-vulkan-drivers"
    );
    eprintln!("skipped: no Vulkan driver to render with (apt-get install mesa-vulkan-drivers)");
    false
}

/// Whether `program` runs (`program version_arg` succeeds), for a test that checks against
/// it; without it the test says so and skips, unless `VCR_REQUIRE_CLIENTS` is set (CI sets it),
/// which makes it a failure naming the Debian `package` to install.
pub fn installed(program: &str, version_arg: &str, package: &str) -> bool {
    let found = std::process::Command::new(program)
        .arg(version_arg)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        found || std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
        "{program} is required (VCR_REQUIRE_CLIENTS is set) but missing: apt-get install {package}"
    );
    if !found {
        eprintln!("skipped: no {program} (apt-get install {package})");
    }
    found
}

/// Whether ffmpeg is installed, for the tests that check video against it ([`installed`]).
pub fn ffmpeg() -> bool {
    installed("ffmpeg", "-version", "ffmpeg")
}

/// ffmpeg receiving the stream an SDP file describes and writing its first `frames` frames
/// as raw RGB to its standard output (read it with [`ffmpeg_output`]).
pub fn ffmpeg_receive(
    sdp: &std::path::Path,
    frames: usize,
) -> std::io::Result<std::process::Child> {
    use std::process::{Command, Stdio};
    Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error"])
        .args(["-protocol_whitelist", "file,udp,rtp,srtp"])
        .args(["-reorder_queue_size", "0", "-i"])
        .arg(sdp)
        .args(["-frames:v", &frames.to_string(), "-fps_mode", "passthrough"])
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "-"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
}

/// What an ffmpeg process wrote to its standard output, once it has ended well; its errors
/// where it did not.
pub fn ffmpeg_output(mut child: std::process::Child) -> Result<Vec<u8>, String> {
    use std::io::Read as _;
    let mut out = Vec::new();
    let mut err = String::new();
    if let Some(mut o) = child.stdout.take() {
        o.read_to_end(&mut out).map_err(|e| e.to_string())?;
    }
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    let status = child.wait().map_err(|e| e.to_string())?;
    if status.success() {
        Ok(out)
    } else {
        Err(format!("ffmpeg {status}: {err}"))
    }
}

/// The PSNR (dB) of each of the `frames` RGB frames ffmpeg wrote (`out`) against the frame
/// sent in its place; panics where ffmpeg decoded another number of frames.
pub fn psnr_of_frames<F: AsRef<[u8]>>(
    out: &[u8],
    frames: usize,
    (width, height): (u32, u32),
    sent: &[F],
) -> Vec<f64> {
    let size = (width * height * 3) as usize;
    assert_eq!(
        out.len(),
        frames * size,
        "ffmpeg decoded {} frames of {width}×{height}, not {frames}",
        out.len() as f64 / size as f64
    );
    out.chunks_exact(size)
        .zip(sent)
        .map(|(got, want)| video::codec::psnr_db(got, want.as_ref()).unwrap_or(0.0))
        .collect()
}

/// Waits until another process has bound UDP `port` on `host` (our own bind fails then): the
/// peer is listening. Panics after 30 s.
pub fn wait_until_udp_bound(host: &str, port: u16) {
    let start = std::time::Instant::now();
    while std::net::UdpSocket::bind((host, port)).is_ok() {
        assert!(
            start.elapsed() < std::time::Duration::from_secs(30),
            "nothing listened on UDP port {port} within 30 s"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
}

/// A test picture that moves with `k`, for the video tests and benches: gradients, stripes
/// and a square sliding 4 px a frame; RGB, rows top to bottom.
pub fn moving_picture(width: u32, height: u32, k: u32) -> Vec<u8> {
    let mut rgb = Vec::with_capacity((width * height * 3) as usize);
    for y in 0..height {
        for x in 0..width {
            let inside = (x + 4 * k) % width < 120 && y > 100 && y < 220;
            rgb.extend_from_slice(&if inside {
                [230, 200, 40]
            } else {
                [
                    (x * 255 / width) as u8,
                    (y * 255 / height) as u8,
                    if (x / 40) % 2 == 0 { 90 } else { 140 },
                ]
            });
        }
    }
    rgb
}

/// ffmpeg as an IP camera: `frames` of its 320×240 test pattern at 15 frames/s in real time,
/// H.264 (constrained baseline, a key frame a second) over RTP to `port` on loopback, payload
/// type 96, 1200-byte packets; its SDP written to `sdp_file` where given.
pub fn ffmpeg_camera(
    port: u16,
    frames: u32,
    sdp_file: Option<&std::path::Path>,
) -> std::io::Result<std::process::Child> {
    let mut c = ffmpeg_camera_command(frames, sdp_file);
    c.arg(format!("rtp://127.0.0.1:{port}?pkt_size=1200"));
    c.spawn()
}

/// The same camera as SRTP (AES_CM_128_HMAC_SHA1_80) under `material` (key and salt, base64,
/// as `a=crypto`'s `inline:` takes them): ffmpeg's own SRTP, its SDP (where written) with
/// ffmpeg's `a=crypto` line.
pub fn ffmpeg_srtp_camera(
    port: u16,
    frames: u32,
    sdp_file: &std::path::Path,
    material: &str,
) -> std::io::Result<std::process::Child> {
    let mut c = ffmpeg_camera_command(frames, Some(sdp_file));
    c.args(["-srtp_out_suite", "AES_CM_128_HMAC_SHA1_80"])
        .args(["-srtp_out_params", material])
        .arg(format!("srtp://127.0.0.1:{port}?pkt_size=1200"));
    c.spawn()
}

/// ffmpeg as an IP camera sending `frames` of H.264 over RTP: its destination (`rtp://…`) is
/// the caller's last argument.
pub fn ffmpeg_camera_command(
    frames: u32,
    sdp_file: Option<&std::path::Path>,
) -> std::process::Command {
    let mut c = std::process::Command::new("ffmpeg");
    c.args(["-hide_banner", "-loglevel", "error", "-re", "-f", "lavfi"])
        .args([
            "-i",
            "testsrc=size=320x240:rate=15",
            "-frames:v",
            &frames.to_string(),
        ])
        .args([
            "-c:v",
            "libx264",
            "-profile:v",
            "baseline",
            "-g",
            "15",
            "-pix_fmt",
            "yuv420p",
        ])
        .args(["-f", "rtp", "-payload_type", "96"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null());
    if let Some(sdp) = sdp_file {
        c.arg("-sdp_file").arg(sdp);
    }
    c
}

pub mod golden {
    //! Golden images: a frame against its reference PNG by mean FLIP error. On a mismatch the
    //! actual frame and a FLIP difference image are written beside the reference as
    //! `NAME.actual.png` and `NAME.diff.png` (git-ignored); `VCR_BLESS=1` writes the frame as
    //! the new reference instead.

    use std::path::Path;

    use render::Image;

    /// Mean FLIP error between two frames of one size, and the error image (RGBA).
    pub fn flip(reference: &Image, test: &Image) -> Result<(f32, Image), String> {
        let err = flip_image(reference, test)?;
        let mean = nv_flip::FlipPool::from_image(&err).mean();
        let diff = err.apply_color_lut(&nv_flip::magma_lut());
        let image = Image {
            width: diff.width(),
            height: diff.height(),
            rgba: diff
                .to_vec()
                .chunks_exact(3)
                .flat_map(|p| [p[0], p[1], p[2], 255])
                .collect(),
        };
        Ok((mean, image))
    }

    /// The FLIP error of each pixel (row by row) between two frames of one size.
    pub fn flip_per_pixel(reference: &Image, test: &Image) -> Result<Vec<f32>, String> {
        Ok(flip_image(reference, test)?.to_vec())
    }

    /// FLIP's error image between two frames of one size.
    fn flip_image(reference: &Image, test: &Image) -> Result<nv_flip::FlipImageFloat, String> {
        if (reference.width, reference.height) != (test.width, test.height) {
            return Err(format!(
                "frame size changed: {}×{} against {}×{}",
                test.width, test.height, reference.width, reference.height
            ));
        }
        let a =
            nv_flip::FlipImageRgb8::with_data(reference.width, reference.height, &reference.rgb());
        let b = nv_flip::FlipImageRgb8::with_data(test.width, test.height, &test.rgb());
        Ok(nv_flip::flip(a, b, nv_flip::DEFAULT_PIXELS_PER_DEGREE))
    }

    /// Compares `actual` with `dir/NAME.png` within `threshold` mean FLIP; returns the error.
    pub fn compare(dir: &Path, name: &str, actual: &Image, threshold: f32) -> Result<f32, String> {
        let path = dir.join(format!("{name}.png"));
        let png = |i: &Image| i.to_png().map_err(|e| e.to_string());
        let write = |p: &Path, bytes: Vec<u8>| {
            std::fs::write(p, bytes).map_err(|e| format!("{}: {e}", p.display()))
        };
        if std::env::var_os("VCR_BLESS").is_some() {
            write(&path, png(actual)?)?;
            return Ok(0.0);
        }
        let bytes = std::fs::read(&path).map_err(|e| {
            format!(
                "{}: {e} (run `cargo xtask bless` to create it)",
                path.display()
            )
        })?;
        let reference = Image::from_png(&bytes).map_err(|e| e.to_string())?;
        let (mean, diff) = flip(&reference, actual)?;
        if mean <= threshold {
            return Ok(mean);
        }
        let actual_path = dir.join(format!("{name}.actual.png"));
        let diff_path = dir.join(format!("{name}.diff.png"));
        write(&actual_path, png(actual)?)?;
        write(&diff_path, png(&diff)?)?;
        Err(format!(
            "{name}: mean FLIP {mean:.5} > {threshold}; wrote {} and {}",
            actual_path.display(),
            diff_path.display()
        ))
    }
}

/// A Python that imports `module` (from the package `package`) for the independent clients,
/// or `None` (with a note) where there is none; `VCR_REQUIRE_CLIENTS=1` (set by CI) makes its
/// absence a failure.
pub fn python_with(module: &str, package: &str) -> Option<String> {
    let python = std::env::var("VCR_TEST_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = std::process::Command::new(&python)
        .args(["-c", &format!("import {module}")])
        .status()
        .is_ok_and(|s| s.success());
    if ok {
        return Some(python);
    }
    assert!(
        std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
        "{python} with the `{package}` package is required (VCR_REQUIRE_CLIENTS is set)"
    );
    eprintln!("skipped: no {python} with the `{package}` package (pip install {package})");
    None
}

/// A free UDP port on loopback (bound, then let go).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// A free TCP port on loopback (bound, then let go).
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .unwrap_or(0)
}

/// The system's Python with GStreamer's introspection (`python3-gi`, `gir1.2-gstreamer-1.0`),
/// for the GStreamer pipelines that need signals `gst-launch-1.0` cannot connect; None where
/// it is missing (said), a failure where `VCR_REQUIRE_CLIENTS` is set.
pub fn python_with_gstreamer() -> Option<&'static str> {
    let python = "/usr/bin/python3";
    let found = std::process::Command::new(python)
        .args(["-c", "import gi; gi.require_version('Gst', '1.0')"])
        .stderr(std::process::Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        found || std::env::var_os("VCR_REQUIRE_CLIENTS").is_none(),
        "GStreamer's Python bindings are required (VCR_REQUIRE_CLIENTS is set): \
         apt-get install python3-gi gir1.2-gstreamer-1.0"
    );
    if !found {
        eprintln!(
            "skipped: no GStreamer Python bindings (apt-get install python3-gi gir1.2-gstreamer-1.0)"
        );
    }
    found.then_some(python)
}

/// GStreamer as a camera's retransmissions' other end (`tests/clients/gst_rtx.py`: a
/// receiver that asks, a sender that answers).
pub fn gst_rtx_script() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("clients/gst_rtx.py")
}
