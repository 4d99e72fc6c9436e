//! How a site differs from its configuration: bricks off their configured places, bricks the
//! configuration does not know, and changes during a run. The simulated site builds from it;
//! the configuration file's `[site]` is it.

use serde::{Deserialize, Serialize};

/// How the simulated site differs from the configuration: its bricks lie off the configured
/// places, it has bricks the configuration does not know, and it changes during a run.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SiteDifference {
    /// Added to each configured brick in turn: dx, dy, dz (m) and dyaw (rad).
    pub brick_offsets: Vec<[f64; 4]>,
    /// Bricks at the site the configuration does not know: x, y, z, yaw; numbered after the
    /// configured ones.
    pub unknown_bricks: Vec<[f64; 4]>,
    /// Changes at their times (s from the start).
    pub changes: Vec<SiteChange>,
}

/// One scheduled change: `brick` and `to` move that brick (numbered from 1: the configured
/// bricks, then the unknown ones, then the added ones), `brick` alone removes it, `to` alone
/// adds one.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteChange {
    pub at_s: f64,
    #[serde(default)]
    pub brick: Option<usize>,
    #[serde(default)]
    pub to: Option<[f64; 4]>,
}

impl SiteDifference {
    /// The site's bricks at the start: the configured ones with their offsets, then the
    /// unknown ones.
    pub fn bricks(&self, configured: &[[f64; 4]]) -> Vec<[f64; 4]> {
        let mut out: Vec<[f64; 4]> = configured
            .iter()
            .enumerate()
            .map(|(k, b)| {
                let o = self.brick_offsets.get(k).copied().unwrap_or_default();
                core::array::from_fn(|i| b[i] + o[i])
            })
            .collect();
        out.extend(&self.unknown_bricks);
        out
    }

    /// Checks the numbers; names the bad one.
    pub fn validate(&self) -> Result<(), String> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !self
            .brick_offsets
            .iter()
            .chain(&self.unknown_bricks)
            .all(|b| finite(b))
        {
            return Err(
                "site: a brick offset or unknown brick holds a number that is not finite".into(),
            );
        }
        validate_changes(&self.changes)
    }
}

/// Checks each scheduled change; names the first bad one.
pub fn validate_changes(changes: &[SiteChange]) -> Result<(), String> {
    for (k, c) in changes.iter().enumerate() {
        let ok = c.at_s.is_finite()
            && c.at_s >= 0.0
            && (c.brick.is_some() || c.to.is_some())
            && c.brick != Some(0)
            && c.to.is_none_or(|b| b.iter().all(|v| v.is_finite()));
        if !ok {
            return Err(format!(
                "site: change {} needs at_s ≥ 0 and a brick (from 1) or a finite `to`, or both",
                k + 1
            ));
        }
    }
    Ok(())
}
