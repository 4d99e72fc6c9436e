//! The registered world in a small message: what the site side sends after each depth frame.
//! Poses in millimetres and tenths of a degree, a few dozen bytes a brick: where a serial or
//! CAN link cannot carry depth images (a 320×240 frame with its noise is about 120 kB
//! compressed), this fits in a handful of frames. Little-endian throughout.

use crate::DepthError;
use crate::register::{Counts, Unexplained};
use crate::world::{Change, ObjectState, WorldModel, WorldObject};

const MAGIC: &[u8; 4] = b"VCRW";
const VERSION: u8 = 1;
/// Objects, changes and unexplained clusters a message carries at most each.
pub const MAX_ITEMS: usize = 64;

/// One brick as the message carries it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ObjectReport {
    pub id: u32,
    pub state: ObjectState,
    /// Where the configuration put it, if it did.
    pub configured: Option<crate::BrickPose>,
    pub pose: crate::BrickPose,
    pub residual_m: Option<f64>,
    pub points: usize,
}

/// The world after one depth frame.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct WorldMessage {
    pub frame: u32,
    /// The depth frame's capture time, robot clock.
    pub capture_us: u64,
    pub objects: Vec<ObjectReport>,
    pub changes: Vec<Change>,
    pub unexplained: Vec<Unexplained>,
    pub counts: Counts,
    /// Why the frame was not registered, where it was not (the world is as before).
    pub refused: Option<String>,
}

impl WorldMessage {
    /// The world's state after a frame and the changes it made.
    pub fn of(
        world: &WorldModel,
        frame: u32,
        capture_us: u64,
        changes: &[Change],
        counts: Counts,
    ) -> Self {
        Self {
            frame,
            capture_us,
            objects: world
                .objects
                .iter()
                .take(MAX_ITEMS)
                .map(ObjectReport::of)
                .collect(),
            changes: changes.iter().take(MAX_ITEMS).copied().collect(),
            unexplained: world.unexplained.iter().take(MAX_ITEMS).copied().collect(),
            counts,
            refused: None,
        }
    }
}

impl WorldMessage {
    /// The poses of the bricks the site has (not removed), in id order: what the collision
    /// scene takes.
    pub fn present_poses(&self) -> Vec<crate::BrickPose> {
        self.objects
            .iter()
            .filter(|o| o.state != ObjectState::Removed)
            .map(|o| o.pose)
            .collect()
    }

    /// The warning for an operator closing the gripper at `grip_m` (base frame): where the
    /// site has no brick but the configuration put one there.
    pub fn grasp_warning(&self, grip_m: [f64; 3], brick_size_m: [f64; 3]) -> Option<String> {
        let at = |p: &crate::BrickPose| {
            let local = collision::scene::base_from_brick(p)
                .inverse_transform_point(&nalgebra::Point3::from(grip_m));
            local.x.abs() <= 0.5 * brick_size_m[0]
                && (-0.02..=brick_size_m[1] + 0.02).contains(&local.y)
                && local.z.abs() <= 0.5 * brick_size_m[2] + 0.03
        };
        let present = |o: &&ObjectReport| o.state != ObjectState::Removed;
        if self.objects.iter().filter(present).any(|o| at(&o.pose)) {
            return None;
        }
        let o = self
            .objects
            .iter()
            .find(|o| o.configured.as_ref().is_some_and(at))?;
        Some(if o.state == ObjectState::Removed {
            format!(
                "grasping where the site has no brick: brick {} was removed",
                o.id
            )
        } else {
            let (d, _) = crate::fit::pose_error(&o.pose, &o.configured.unwrap_or(o.pose));
            format!(
                "grasping where the site has no brick: brick {} lies {:.0} mm from its configured place",
                o.id,
                d * 1e3
            )
        })
    }
}

impl ObjectReport {
    fn of(o: &WorldObject) -> Self {
        Self {
            id: o.id,
            state: o.state,
            configured: o.configured,
            pose: o.pose,
            residual_m: o.residual_m,
            points: o.points,
        }
    }
}

fn mm(v: f64) -> i32 {
    (v * 1000.0)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}
fn decideg(rad: f64) -> i16 {
    (rad.to_degrees() * 10.0).round().rem_euclid(3600.0) as i16
}
fn put_pose(out: &mut Vec<u8>, p: &crate::BrickPose) {
    for v in &p[..3] {
        out.extend_from_slice(&mm(*v).to_le_bytes());
    }
    out.extend_from_slice(&decideg(p[3]).to_le_bytes());
}

/// The message's bytes.
pub fn encode(m: &WorldMessage) -> Vec<u8> {
    let mut out = Vec::with_capacity(64 + 40 * m.objects.len());
    out.extend_from_slice(MAGIC);
    out.push(VERSION);
    out.extend_from_slice(&m.frame.to_le_bytes());
    out.extend_from_slice(&m.capture_us.to_le_bytes());
    let c = &m.counts;
    for n in [c.returns, c.robot, c.surface, c.clustered, c.clusters] {
        out.extend_from_slice(&(n.min(u32::MAX as usize) as u32).to_le_bytes());
    }
    let refused = m.refused.as_deref().unwrap_or("");
    let mut cut = refused.len().min(255);
    while !refused.is_char_boundary(cut) {
        cut -= 1;
    }
    let refused = &refused.as_bytes()[..cut];
    out.push(refused.len() as u8);
    out.extend_from_slice(refused);
    out.push(m.objects.len().min(MAX_ITEMS) as u8);
    for o in m.objects.iter().take(MAX_ITEMS) {
        out.extend_from_slice(&(o.id.min(u32::from(u16::MAX)) as u16).to_le_bytes());
        let state = match o.state {
            ObjectState::Configured => 0u8,
            ObjectState::Registered => 1,
            ObjectState::Removed => 2,
        };
        out.push(state | if o.configured.is_some() { 0x80 } else { 0 });
        put_pose(&mut out, &o.pose);
        if let Some(c) = &o.configured {
            put_pose(&mut out, c);
        }
        let r = o
            .residual_m
            .map_or(u16::MAX, |r| (r * 1e5).round().clamp(0.0, 65534.0) as u16);
        out.extend_from_slice(&r.to_le_bytes());
        out.extend_from_slice(&(o.points.min(65535) as u16).to_le_bytes());
    }
    out.push(m.changes.len().min(MAX_ITEMS) as u8);
    for c in m.changes.iter().take(MAX_ITEMS) {
        let (kind, id, by_m, by_deg) = match *c {
            Change::Moved { id, by_m, by_deg } => (0u8, id, by_m, by_deg),
            Change::Added { id } => (1, id, 0.0, 0.0),
            Change::Removed { id } => (2, id, 0.0, 0.0),
        };
        out.push(kind);
        out.extend_from_slice(&(id.min(u32::from(u16::MAX)) as u16).to_le_bytes());
        out.extend_from_slice(&mm(by_m).to_le_bytes());
        out.extend_from_slice(&((by_deg * 10.0).round().clamp(0.0, 1800.0) as u16).to_le_bytes());
    }
    out.push(m.unexplained.len().min(MAX_ITEMS) as u8);
    for u in m.unexplained.iter().take(MAX_ITEMS) {
        for v in u.centroid_m {
            out.extend_from_slice(&mm(v).to_le_bytes());
        }
        out.extend_from_slice(&(u.points.min(u32::MAX as usize) as u32).to_le_bytes());
        let residual_mm = (u.residual_m * 1000.0)
            .round()
            .clamp(0.0, f64::from(u32::MAX));
        out.extend_from_slice(&(residual_mm as u32).to_le_bytes());
    }
    out
}

/// Reads little-endian fields off a message, each short read an error.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], DepthError> {
        if self.0.len() < n {
            return Err(DepthError::Datagram("a world message cut short".into()));
        }
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8, DepthError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, DepthError> {
        let b = self.take(2)?;
        Ok(u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Result<u32, DepthError> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn i32(&mut self) -> Result<i32, DepthError> {
        Ok(self.u32()? as i32)
    }
    fn u64(&mut self) -> Result<u64, DepthError> {
        Ok(u64::from(self.u32()?) | (u64::from(self.u32()?) << 32))
    }
    /// A count of items, at most [`MAX_ITEMS`].
    fn count(&mut self) -> Result<u8, DepthError> {
        let n = self.u8()?;
        if usize::from(n) > MAX_ITEMS {
            return Err(DepthError::Datagram(format!(
                "a world message of {n} items in a list (at most {MAX_ITEMS})"
            )));
        }
        Ok(n)
    }

    fn pose(&mut self) -> Result<crate::BrickPose, DepthError> {
        let x = f64::from(self.i32()?) * 1e-3;
        let y = f64::from(self.i32()?) * 1e-3;
        let z = f64::from(self.i32()?) * 1e-3;
        let decideg = self.u16()?;
        if decideg >= 3600 {
            return Err(DepthError::Datagram(
                "a world message's yaw beyond a turn".into(),
            ));
        }
        Ok([x, y, z, (f64::from(decideg) * 0.1).to_radians()])
    }
}

/// Whether a datagram is a world message (and not a depth frame's piece).
pub fn is_world_message(datagram: &[u8]) -> bool {
    datagram.starts_with(MAGIC)
}

/// A message from its bytes; anything malformed is refused with its reason.
pub fn decode(bytes: &[u8]) -> Result<WorldMessage, DepthError> {
    let mut r = Reader(bytes);
    if r.take(4)? != MAGIC {
        return Err(DepthError::Datagram("not a world message".into()));
    }
    if r.u8()? != VERSION {
        return Err(DepthError::Datagram(
            "an unknown version of the world message".into(),
        ));
    }
    let frame = r.u32()?;
    let capture_us = r.u64()?;
    let mut n = [0usize; 5];
    for v in &mut n {
        *v = r.u32()? as usize;
    }
    let counts = Counts {
        returns: n[0],
        robot: n[1],
        surface: n[2],
        clustered: n[3],
        clusters: n[4],
    };
    let len = usize::from(r.u8()?);
    let refused = String::from_utf8(r.take(len)?.to_vec())
        .map_err(|_| DepthError::Datagram("a world message's reason is not UTF-8".into()))?;
    let mut objects = Vec::new();
    for _ in 0..r.count()? {
        let id = u32::from(r.u16()?);
        let s = r.u8()?;
        let state = match s & 0x7f {
            0 => ObjectState::Configured,
            1 => ObjectState::Registered,
            2 => ObjectState::Removed,
            _ => return Err(DepthError::Datagram("an object in an unknown state".into())),
        };
        let pose = r.pose()?;
        let configured = if s & 0x80 != 0 { Some(r.pose()?) } else { None };
        let residual = r.u16()?;
        let points = usize::from(r.u16()?);
        objects.push(ObjectReport {
            id,
            state,
            configured,
            pose,
            residual_m: (residual != u16::MAX).then(|| f64::from(residual) * 1e-5),
            points,
        });
    }
    let mut changes = Vec::new();
    for _ in 0..r.count()? {
        let kind = r.u8()?;
        let id = u32::from(r.u16()?);
        let by_m = f64::from(r.i32()?) * 1e-3;
        let by_decideg = r.u16()?;
        if by_decideg > 1800 {
            return Err(DepthError::Datagram(
                "a world message's turn beyond a half-turn".into(),
            ));
        }
        let by_deg = f64::from(by_decideg) * 0.1;
        changes.push(match kind {
            0 => Change::Moved { id, by_m, by_deg },
            1 => Change::Added { id },
            2 => Change::Removed { id },
            _ => return Err(DepthError::Datagram("a change of an unknown kind".into())),
        });
    }
    let mut unexplained = Vec::new();
    for _ in 0..r.count()? {
        let c = [r.i32()?, r.i32()?, r.i32()?].map(|v| f64::from(v) * 1e-3);
        let points = r.u32()? as usize;
        let residual_m = f64::from(r.u32()?) * 1e-3;
        unexplained.push(Unexplained {
            centroid_m: c,
            points,
            residual_m,
        });
    }
    if !r.0.is_empty() {
        return Err(DepthError::Datagram(
            "a world message with bytes beyond its end".into(),
        ));
    }
    Ok(WorldMessage {
        frame,
        capture_us,
        objects,
        changes,
        unexplained,
        counts,
        refused: (!refused.is_empty()).then_some(refused),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_message_survives_its_bytes_to_the_millimetre() {
        let m = WorldMessage {
            frame: 7,
            capture_us: 1_234_567,
            objects: vec![
                ObjectReport {
                    id: 1,
                    state: ObjectState::Registered,
                    configured: Some([1.2, 0.0, 0.0, 1.5]),
                    pose: [1.2414, 0.0, -0.0123, 1.52],
                    residual_m: Some(0.0021),
                    points: 312,
                },
                ObjectReport {
                    id: 3,
                    state: ObjectState::Registered,
                    configured: None,
                    pose: [0.8, 0.053, -0.6, -0.3],
                    residual_m: None,
                    points: 0,
                },
            ],
            changes: vec![
                Change::Moved {
                    id: 1,
                    by_m: 0.042,
                    by_deg: 1.5,
                },
                Change::Added { id: 3 },
            ],
            unexplained: vec![Unexplained {
                centroid_m: [0.6, 0.1, -1.0],
                points: 900,
                residual_m: 0.03,
            }],
            counts: Counts {
                returns: 70_000,
                robot: 9000,
                surface: 60_000,
                clustered: 1200,
                clusters: 3,
            },
            refused: None,
        };
        let bytes = encode(&m);
        assert!(bytes.len() < 160, "{} bytes", bytes.len());
        let back = decode(&bytes).unwrap();
        assert_eq!(back.objects.len(), 2);
        for (a, b) in back.objects.iter().zip(&m.objects) {
            assert_eq!(a.id, b.id);
            let (d, turn) = crate::fit::pose_error(&a.pose, &b.pose);
            assert!(d < 0.001 && turn < 0.1f64.to_radians(), "{a:?}");
        }
        assert_eq!(back.changes[1], Change::Added { id: 3 });
        assert_eq!(back.counts, m.counts);
        assert_eq!(back.unexplained[0].points, 900);
        for cut in 0..bytes.len() {
            assert!(decode(&bytes[..cut]).is_err(), "cut at {cut}");
        }
    }
}
