//! The site's fixed frames as `/tf_static` states them (`tf2_msgs/TFMessage`): each transform
//! is a child frame's pose in its parent, the latest for a child replacing the one before, as
//! tf2's buffer keeps them; a frame's pose in another is the chain of parents between them.

use std::collections::HashMap;

use nalgebra::Isometry3;

use crate::msg::TfMessage;

/// A frame looked up in a tree that does not join it to the frame asked for.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum TfLookupError {
    #[error("no /tf_static names frame {frame:?} (it has {known:?})")]
    Unknown { frame: String, known: Vec<String> },
    #[error("frame {child:?} leads up to {root:?} on /tf_static, not to {parent:?}")]
    NotJoined {
        parent: String,
        child: String,
        root: String,
    },
    #[error("/tf_static's frames loop back through {0:?}")]
    Loop(String),
}

/// The static frames received so far: each child's parent and its pose there.
#[derive(Clone, Debug, Default)]
pub struct StaticTree {
    parent_from_child: HashMap<String, (String, Isometry3<f64>)>,
}

impl StaticTree {
    /// Takes a message's transforms; returns how many were refused (a frame its own parent, an
    /// unnamed frame, a quaternion that is not a rotation: not finite or of zero length).
    pub fn take(&mut self, message: &TfMessage) -> usize {
        let mut refused = 0;
        for t in &message.transforms {
            let (parent, child) = (bare(&t.header.frame_id), bare(&t.child_frame_id));
            match t.transform.to_isometry() {
                Some(pose) if !parent.is_empty() && !child.is_empty() && parent != child => {
                    self.parent_from_child
                        .insert(child.to_owned(), (parent.to_owned(), pose));
                }
                _ => refused += 1,
            }
        }
        refused
    }

    /// `child`'s pose in `parent`, through the chain of parents from `child` up.
    pub fn parent_from_child(
        &self,
        parent: &str,
        child: &str,
    ) -> Result<Isometry3<f64>, TfLookupError> {
        let (parent, child) = (bare(parent), bare(child));
        if !self.parent_from_child.contains_key(child) && child != parent {
            let mut known: Vec<String> = self.parent_from_child.keys().cloned().collect();
            known.sort();
            return Err(TfLookupError::Unknown {
                frame: child.to_owned(),
                known,
            });
        }
        let mut pose = Isometry3::identity();
        let mut frame = child;
        for _ in 0..=self.parent_from_child.len() {
            if frame == parent {
                return Ok(pose);
            }
            let Some((up, up_from_frame)) = self.parent_from_child.get(frame) else {
                return Err(TfLookupError::NotJoined {
                    parent: parent.to_owned(),
                    child: child.to_owned(),
                    root: frame.to_owned(),
                });
            };
            pose = up_from_frame * pose;
            frame = up;
        }
        Err(TfLookupError::Loop(child.to_owned()))
    }
}

/// tf2 names frames without a leading slash; ROS 1 drivers still send one.
fn bare(frame: &str) -> &str {
    frame.trim_start_matches('/')
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::msg::{Quaternion as QuaternionMsg, Time, TransformStamped};
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3 as V3};

    fn stamped(parent: &str, child: &str, pose: &Isometry3<f64>) -> TransformStamped {
        TransformStamped::new(parent.into(), child.into(), Time::default(), pose)
    }

    #[test]
    fn a_frame_in_another_is_the_chain_of_its_parents() {
        let base_from_link = Isometry3::new(V3::new(1.0, 2.0, -1.5), V3::new(0.0, 0.7, 0.0));
        // The optical frame of a RealSense's depth: rpy (-90°, 0, -90°) below its link.
        let link_from_optical = Isometry3::from_parts(
            Translation3::new(0.0, 0.015, 0.0),
            UnitQuaternion::from_euler_angles(-90f64.to_radians(), 0.0, -90f64.to_radians()),
        );
        let mut tree = StaticTree::default();
        let refused = tree.take(&TfMessage {
            transforms: vec![
                stamped(
                    "camera_link",
                    "camera_depth_optical_frame",
                    &link_from_optical,
                ),
                stamped("/base_link", "camera_link", &base_from_link),
            ],
        });
        assert_eq!(refused, 0);
        let got = tree
            .parent_from_child("base_link", "camera_depth_optical_frame")
            .unwrap();
        let want = base_from_link * link_from_optical;
        let p = Point3::new(0.1, -0.2, 2.0);
        assert!(((got * p) - (want * p)).norm() < 1e-12);
        // The optical axis (z) points along the link's x, as REP 103 has it.
        let z = link_from_optical * V3::z();
        assert!((z - V3::x()).norm() < 1e-12, "{z}");
        assert!(tree.parent_from_child("base_link", "base_link").is_ok());

        // A newer transform for a child replaces the older.
        let moved = Isometry3::translation(0.0, 0.0, 0.5);
        tree.take(&TfMessage {
            transforms: vec![stamped("base_link", "camera_link", &moved)],
        });
        let got = tree.parent_from_child("base_link", "camera_link").unwrap();
        assert!((got.translation.vector.z - 0.5).abs() < 1e-12);
    }

    #[test]
    fn unknown_unjoined_looping_and_malformed_frames_are_named() {
        let mut tree = StaticTree::default();
        let one = Isometry3::translation(1.0, 0.0, 0.0);
        let mut bad = stamped("a", "b", &one);
        bad.transform.rotation = QuaternionMsg::default();
        let mut nan = stamped("a", "c", &one);
        nan.transform.translation.x = f64::NAN;
        let refused = tree.take(&TfMessage {
            transforms: vec![
                bad,
                nan,
                stamped("x", "x", &one),
                stamped("", "y", &one),
                stamped("map", "camera_link", &one),
                stamped("p", "q", &one),
                stamped("q", "p", &one),
            ],
        });
        assert_eq!(refused, 4);
        let e = tree
            .parent_from_child("base_link", "camera_depth_optical_frame")
            .unwrap_err();
        assert!(
            matches!(&e, TfLookupError::Unknown { known, .. } if known.contains(&"camera_link".to_owned())),
            "{e}"
        );
        let e = tree
            .parent_from_child("base_link", "camera_link")
            .unwrap_err();
        assert!(e.to_string().contains("\"map\""), "{e}");
        let e = tree.parent_from_child("base_link", "p").unwrap_err();
        assert_eq!(e, TfLookupError::Loop("p".into()));
    }
}
