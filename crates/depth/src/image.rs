//! Depth images and their wire form. A frame travels as millimetres in 16 bits (0: no return),
//! compressed with zstd and cut into datagrams small enough for any network's MTU; the
//! receiver puts a frame back together only when every piece of it came, and drops a frame
//! whose pieces stop coming once a newer frame is complete.

use nalgebra::{Isometry3, Point3};

use crate::DepthError;
use optics::camera::Intrinsics;

/// One depth image: z along the optical axis (m), row-major, NaN where there is no return.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    /// On the robot's clock.
    pub capture_us: u64,
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    /// The point a pixel's depth puts in the sensor's optical frame.
    pub fn point(&self, i: &Intrinsics, x: u32, y: u32) -> Option<Point3<f64>> {
        let z = f64::from(*self.depth_m.get((y * self.width + x) as usize)?);
        z.is_finite().then(|| {
            Point3::new(
                (f64::from(x) + 0.5 - i.cx_px) * z / i.fx_px,
                (f64::from(y) + 0.5 - i.cy_px) * z / i.fy_px,
                z,
            )
        })
    }

    /// Every return as a point in the base frame, with its pixel index.
    pub fn points(
        &self,
        i: &Intrinsics,
        base_from_sensor: &Isometry3<f64>,
    ) -> Vec<(u32, Point3<f64>)> {
        let mut out = Vec::with_capacity(self.depth_m.len());
        for y in 0..self.height {
            for x in 0..self.width {
                if let Some(p) = self.point(i, x, y) {
                    out.push((y * self.width + x, base_from_sensor * p));
                }
            }
        }
        out
    }
}

/// Every `factor`-th pixel each way, and the intrinsics that put each at its true ray: what
/// the site sends for display and recording beside the registered world (a 320×240 frame at 4:
/// 80×60, a few datagrams).
pub fn decimate(image: &DepthImage, i: &Intrinsics, factor: u32) -> (DepthImage, Intrinsics) {
    let f = factor.max(1);
    let (w, h) = (image.width / f, image.height / f);
    // The pixel kept of each block is its (f/2 − ½)-th: its centre is f·(x' + ½) − ½ before.
    let off = (f - 1) / 2;
    let mut depth_m = Vec::with_capacity((w * h) as usize);
    for y in 0..h {
        for x in 0..w {
            depth_m.push(image.depth_m[((y * f + off) * image.width + x * f + off) as usize]);
        }
    }
    (
        DepthImage {
            width: w,
            height: h,
            capture_us: image.capture_us,
            depth_m,
        },
        decimated(i, f),
    )
}

/// The intrinsics of an image decimated by `factor` as [`decimate`] does it.
pub fn decimated(i: &Intrinsics, factor: u32) -> Intrinsics {
    let f = factor.max(1);
    let shift = f64::from((f - 1) / 2) + 0.5 - 0.5 * f64::from(f);
    Intrinsics {
        width_px: i.width_px / f,
        height_px: i.height_px / f,
        fx_px: i.fx_px / f64::from(f),
        fy_px: i.fy_px / f64::from(f),
        cx_px: (i.cx_px - shift) / f64::from(f),
        cy_px: (i.cy_px - shift) / f64::from(f),
    }
}

/// A frame on the wire: "VCRD", the format's version, then this header, then the zstd'd
/// millimetres. Version 2 is version 1 with the sender's transport-wide number (as the
/// cameras' RTP carries it, for the uplink's rate control) after the header.
const MAGIC: &[u8; 4] = b"VCRD";
const VERSION: u8 = 1;
const VERSION_NUMBERED: u8 = 2;
/// The most a datagram carries of a frame (a numbered one two bytes more).
pub const FRAGMENT_BYTES: usize = 1200;
/// magic 4, version 1, frame id 4, piece 2, pieces 2.
const FRAGMENT_HEADER: usize = 13;
/// The transport-wide number's bytes in a numbered piece.
const NUMBER_BYTES: usize = 2;

/// A frame's bytes: capture time, size, and its compressed millimetres.
pub fn encode(image: &DepthImage) -> Vec<u8> {
    let mut raw = Vec::with_capacity(image.depth_m.len() * 2);
    for z in &image.depth_m {
        let mm = if z.is_finite() {
            (f64::from(*z) * 1000.0).round().clamp(1.0, 65535.0) as u16
        } else {
            0
        };
        raw.extend_from_slice(&mm.to_le_bytes());
    }
    let packed = zstd::bulk::compress(&raw, 1).unwrap_or_default();
    let mut out = Vec::with_capacity(12 + packed.len());
    out.extend_from_slice(&image.capture_us.to_le_bytes());
    out.extend_from_slice(&(image.width as u16).to_le_bytes());
    out.extend_from_slice(&(image.height as u16).to_le_bytes());
    out.extend_from_slice(&packed);
    out
}

/// A frame from its bytes, checked against the size the sensor's calibration gives.
pub fn decode(bytes: &[u8], want: &Intrinsics) -> Result<DepthImage, DepthError> {
    let bad = |why: &str| DepthError::Datagram(why.into());
    if bytes.len() < 12 {
        return Err(bad("a frame shorter than its header"));
    }
    let capture_us = u64::from_le_bytes(bytes[0..8].try_into().map_err(|_| bad("header"))?);
    let width = u32::from(u16::from_le_bytes([bytes[8], bytes[9]]));
    let height = u32::from(u16::from_le_bytes([bytes[10], bytes[11]]));
    if (width, height) != (want.width_px, want.height_px) {
        return Err(DepthError::Size {
            got: (width * height) as usize,
            width: want.width_px,
            height: want.height_px,
        });
    }
    let n = (width * height) as usize;
    let raw = zstd::bulk::decompress(&bytes[12..], 2 * n)
        .map_err(|e| DepthError::Datagram(format!("the frame does not decompress: {e}")))?;
    if raw.len() != 2 * n {
        return Err(DepthError::Size {
            got: raw.len() / 2,
            width,
            height,
        });
    }
    let depth_m = raw
        .chunks_exact(2)
        .map(|b| match u16::from_le_bytes([b[0], b[1]]) {
            0 => f32::NAN,
            mm => f32::from(mm) / 1000.0,
        })
        .collect();
    Ok(DepthImage {
        width,
        height,
        capture_us,
        depth_m,
    })
}

/// A frame's bytes cut into datagrams.
pub fn fragments(frame_id: u32, bytes: &[u8]) -> Vec<Vec<u8>> {
    let chunk = FRAGMENT_BYTES - FRAGMENT_HEADER;
    let count = bytes.len().div_ceil(chunk).max(1);
    (0..count)
        .map(|k| {
            let body = &bytes[(k * chunk).min(bytes.len())..((k + 1) * chunk).min(bytes.len())];
            let mut d = Vec::with_capacity(FRAGMENT_HEADER + body.len());
            d.extend_from_slice(MAGIC);
            d.push(VERSION);
            d.extend_from_slice(&frame_id.to_le_bytes());
            d.extend_from_slice(&(k as u16).to_le_bytes());
            d.extend_from_slice(&(count as u16).to_le_bytes());
            d.extend_from_slice(body);
            d
        })
        .collect()
}

/// A piece of a frame (from [`fragments`]) numbered `seq` on the transport, as it leaves the
/// sender; None where `fragment` is not an unnumbered piece.
pub fn numbered(fragment: &[u8], seq: u16) -> Option<Vec<u8>> {
    if fragment.len() < FRAGMENT_HEADER || &fragment[..4] != MAGIC || fragment[4] != VERSION {
        return None;
    }
    let mut d = Vec::with_capacity(fragment.len() + NUMBER_BYTES);
    d.extend_from_slice(&fragment[..FRAGMENT_HEADER]);
    d[4] = VERSION_NUMBERED;
    d.extend_from_slice(&seq.to_le_bytes());
    d.extend_from_slice(&fragment[FRAGMENT_HEADER..]);
    Some(d)
}

/// A piece's transport-wide number, where it carries one.
pub fn number_of(datagram: &[u8]) -> Option<u16> {
    (datagram.len() >= FRAGMENT_HEADER + NUMBER_BYTES
        && &datagram[..4] == MAGIC
        && datagram[4] == VERSION_NUMBERED)
        .then(|| u16::from_le_bytes([datagram[FRAGMENT_HEADER], datagram[FRAGMENT_HEADER + 1]]))
}

/// A frame being put back together.
#[derive(Debug)]
struct Partial {
    id: u32,
    pieces: Vec<Option<Vec<u8>>>,
    have: usize,
}

/// Puts frames back together from their datagrams.
#[derive(Debug, Default)]
pub struct Reassembler {
    partial: Vec<Partial>,
    newest_done: Option<u32>,
    /// Frames given up: a piece never came, or a newer frame finished first.
    pub frames_lost: u64,
}

/// How many frames may be in pieces at once.
const PARTIAL_FRAMES: usize = 4;

impl Reassembler {
    /// Takes one datagram; returns a frame's bytes when this was its last missing piece.
    pub fn push(&mut self, datagram: &[u8]) -> Result<Option<Vec<u8>>, DepthError> {
        let bad = |why: &str| DepthError::Datagram(why.into());
        if datagram.len() < FRAGMENT_HEADER || &datagram[..4] != MAGIC {
            return Err(bad("not a depth frame's piece"));
        }
        let body_at = match datagram[4] {
            VERSION => FRAGMENT_HEADER,
            VERSION_NUMBERED if datagram.len() >= FRAGMENT_HEADER + NUMBER_BYTES => {
                FRAGMENT_HEADER + NUMBER_BYTES
            }
            VERSION_NUMBERED => return Err(bad("a numbered piece shorter than its header")),
            _ => return Err(bad("an unknown version of the depth format")),
        };
        let id = u32::from_le_bytes(datagram[5..9].try_into().map_err(|_| bad("header"))?);
        let piece = usize::from(u16::from_le_bytes([datagram[9], datagram[10]]));
        let count = usize::from(u16::from_le_bytes([datagram[11], datagram[12]]));
        if count == 0 || piece >= count || count > 4096 {
            return Err(bad("a piece numbered beyond its frame"));
        }
        if self
            .newest_done
            .is_some_and(|n| id.wrapping_sub(n) as i32 <= 0)
        {
            return Ok(None); // late, or a frame already finished
        }
        let at = match self.partial.iter().position(|p| p.id == id) {
            Some(k) => k,
            None => {
                if self.partial.len() == PARTIAL_FRAMES {
                    self.partial.remove(0);
                    self.frames_lost += 1;
                }
                self.partial.push(Partial {
                    id,
                    pieces: vec![None; count],
                    have: 0,
                });
                self.partial.len() - 1
            }
        };
        let p = &mut self.partial[at];
        if p.pieces.len() != count {
            return Err(bad("pieces of one frame disagree on their count"));
        }
        if p.pieces[piece].is_none() {
            p.pieces[piece] = Some(datagram[body_at..].to_vec());
            p.have += 1;
        }
        if p.have < count {
            return Ok(None);
        }
        let done = self.partial.remove(at);
        // Older frames still in pieces are now of no use.
        let before = self.partial.len();
        self.partial.retain(|q| q.id.wrapping_sub(id) as i32 > 0);
        self.frames_lost += (before - self.partial.len()) as u64;
        self.newest_done = Some(id);
        Ok(Some(done.pieces.into_iter().flatten().flatten().collect()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame() -> (Intrinsics, DepthImage) {
        let i = Intrinsics::from_horizontal_fov(64, 48, 60.0);
        let depth_m = (0..64 * 48)
            .map(|k| {
                if k % 7 == 0 {
                    f32::NAN
                } else {
                    1.0 + k as f32 * 1e-3
                }
            })
            .collect();
        let image = DepthImage {
            width: 64,
            height: 48,
            capture_us: 123_456,
            depth_m,
        };
        (i, image)
    }

    #[test]
    fn a_frame_survives_the_wire_to_the_millimetre_in_any_order() {
        let (i, image) = frame();
        let mut pieces = fragments(9, &encode(&image));
        pieces.reverse();
        let mut r = Reassembler::default();
        let mut out = None;
        for p in &pieces {
            assert!(p.len() <= FRAGMENT_BYTES);
            if let Some(b) = r.push(p).unwrap() {
                out = Some(decode(&b, &i).unwrap());
            }
        }
        let got = out.expect("the frame comes back");
        assert_eq!(got.capture_us, image.capture_us);
        for (a, b) in got.depth_m.iter().zip(&image.depth_m) {
            assert!(a.is_nan() == b.is_nan() && (a.is_nan() || (a - b).abs() <= 0.0005));
        }
    }

    #[test]
    fn numbered_pieces_carry_their_number_and_the_same_frame() {
        let (i, image) = frame();
        let plain = fragments(4, &encode(&image));
        let pieces: Vec<Vec<u8>> = plain
            .iter()
            .enumerate()
            .map(|(k, p)| numbered(p, 65_534u16.wrapping_add(k as u16)).unwrap())
            .collect();
        assert_eq!(number_of(&pieces[0]), Some(65_534));
        assert_eq!(number_of(&pieces[2]), Some(0), "the numbers wrap");
        assert_eq!(number_of(&plain[0]), None);
        assert_eq!(numbered(&pieces[0], 1), None, "numbered once");
        assert_eq!(numbered(b"VCRW\x01", 1), None);
        let mut r = Reassembler::default();
        let got: Vec<_> = pieces.iter().filter_map(|p| r.push(p).unwrap()).collect();
        assert_eq!(
            decode(&got[0], &i).unwrap().depth_m.len(),
            image.depth_m.len()
        );
        let mut short = pieces[0][..FRAGMENT_HEADER + 1].to_vec();
        short[4] = VERSION_NUMBERED;
        assert!(r.push(&short).unwrap_err().to_string().contains("shorter"));
    }

    #[test]
    fn a_decimated_pixel_keeps_its_ray() {
        let (i, image) = frame();
        let (small, si) = decimate(&image, &i, 4);
        assert_eq!((small.width, small.height), (16, 12));
        for (x, y) in [(0, 0), (5, 7), (15, 11)] {
            let a = small.point(&si, x, y);
            let b = image.point(&i, 4 * x + 1, 4 * y + 1);
            match (a, b) {
                (Some(a), Some(b)) => assert!((a - b).norm() < 1e-9, "{a} {b}"),
                (a, b) => assert_eq!(a.is_none(), b.is_none()),
            }
        }
    }

    #[test]
    fn a_missing_piece_loses_its_frame_and_nothing_else() {
        let (i, image) = frame();
        let mut r = Reassembler::default();
        let first = fragments(1, &encode(&image));
        let second = fragments(2, &encode(&image));
        for p in first.iter().skip(1) {
            assert_eq!(r.push(p).unwrap(), None);
        }
        let done: Vec<_> = second.iter().filter_map(|p| r.push(p).unwrap()).collect();
        assert_eq!(done.len(), 1);
        assert!(decode(&done[0], &i).is_ok());
        assert_eq!(r.frames_lost, 1);
        assert_eq!(
            r.push(&first[0]).unwrap(),
            None,
            "a late piece of a dropped frame"
        );
    }

    #[test]
    fn malformed_pieces_and_frames_are_named() {
        let (i, image) = frame();
        let mut r = Reassembler::default();
        assert!(r.push(b"VCRD").is_err());
        let mut p = fragments(3, &encode(&image)).remove(0);
        p[11] = 0;
        p[12] = 0;
        assert!(r.push(&p).unwrap_err().to_string().contains("beyond"));
        let other = Intrinsics::from_horizontal_fov(32, 24, 60.0);
        assert!(matches!(
            decode(&encode(&image), &other),
            Err(DepthError::Size { .. })
        ));
        let mut b = encode(&image);
        b.truncate(40);
        assert!(decode(&b, &i).is_err());
    }
}
