//! The robot's geometry and collision: part meshes from the description, gripper–brick
//! contact, grasp and release, ground and self collision (parry). No IO: meshes come in as
//! bytes or are generated, results go out as values.

pub mod cylinders;
pub mod mesh;
pub mod parts;
pub mod scene;
pub mod shapes;
pub mod site;

pub use mesh::{MeshError, TriMesh};
pub use scene::{Clearances, Contact, GraspEvent, Report, Scene};
