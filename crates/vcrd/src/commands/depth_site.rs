//! `vcrd depth-site`: the registration beside a real depth camera, on a computer at the site
//! (`site_sensors::depth_site`), with what its configuration names: `[depth.site]`,
//! `[depth.sensor]`, the configured bricks, `[ros2] domain_id`, the link's key and the robot.

use std::path::Path;

use site_sensors::depth_site::DepthSiteRun;

use crate::args::DepthSiteArgs;

pub fn run(a: &DepthSiteArgs) -> anyhow::Result<String> {
    let (config, _) = config::read(a.config.as_deref())?;
    let robot = config::load_robot(&config)?;
    let key = (!config.link.key_file.is_empty())
        .then(|| config::read_key_file(Path::new(&config.link.key_file)))
        .transpose()?;
    let stop = super::stop_flag(a.end.exit_on_stdin_close)?;
    let site = config.depth.site;
    tracing::info!(
        "depth-site: {:?} on ROS 2 domain {}, the world to {}",
        site.topics,
        config.ros2.domain_id,
        site.to
    );
    let summary = site_sensors::depth_site::run(
        DepthSiteRun {
            robot,
            sensor: config.depth.sensor,
            site,
            bricks: config.scene.bricks,
            key,
            domain_id: config.ros2.domain_id,
            duration_s: a.end.duration,
        },
        &stop,
    )?;
    Ok(serde_json::to_string_pretty(&summary)?)
}
