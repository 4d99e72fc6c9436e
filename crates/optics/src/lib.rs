//! Cameras as geometry, without IO: a site's cameras (pinhole intrinsics in the ROS optical
//! convention, a pose fixed at the site or turning with the swing, a rate: `camera`) and the
//! robot seen through one — its triangles projected, its silhouette, and the overlay error
//! against a picture's edges (`overlay`). Site video, the depth sensor and the renderer's
//! camera views all take their cameras from here.

pub mod camera;
pub mod overlay;
