//! The site's depth sensor and a virtual world kept registered to the site: the sensor's model
//! (pinhole intrinsics, a pose at the site, a rate, a stereo camera's noise growing with the
//! square of the distance: `sensor`), depth images and their wire form (`image`), a z-buffer
//! rasterizer that renders one from a pose of the robot and the bricks (`raster`), the frame's
//! registration — work surface and robot removed, the rest clustered, each brick fitted by ICP
//! against the known cuboid (`register`, `fit`) — and the world model that takes the
//! registered poses and names each change (`world`). No IO: callers bring the frames.

pub mod fit;
pub mod image;
pub mod message;
pub mod raster;
pub mod register;
pub mod sensor;
pub mod site;
pub mod world;

/// A brick's pose as the scene, the configuration and the simulator state it: x, y, z of its
/// bottom face's centre (m, base frame, y up) and yaw about +y (rad).
pub type BrickPose = [f64; 4];

/// Why a depth frame was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DepthError {
    #[error("a depth datagram: {0}")]
    Datagram(String),
    #[error("a depth frame of {got} values is not {width}×{height}")]
    Size { got: usize, width: u32, height: u32 },
    #[error("the depth frame holds no valid distance")]
    Empty,
}
