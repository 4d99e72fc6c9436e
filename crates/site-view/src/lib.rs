//! What the station takes from the site's sensors (their senders are `site-sensors`): each
//! camera's RTP stream received, decoded onto the board the window reads and recorded
//! (`streams`; a machine's own cameras over the fleet in `fleet_video`), the world registered from depth taken in and handed to the control thread
//! (`world_in`), the overlay error measured against the pictures (`overlay_watch`), and a
//! camera's calibration and optical frame as the recording gives them (`camera_frames`). With
//! the simulated robot, the simulated sensors are started here too. A new sensor's station
//! side goes here.

pub mod camera_frames;
mod error;
mod fleet_video;
pub mod overlay_watch;
pub mod streams;
pub mod world_in;

pub use error::SiteViewError;
