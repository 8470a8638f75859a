//! Builds assessors by name for `assess` and `eval`.

use std::path::Path;

use anyhow::{Result, bail};
use stackpick_classify::StabilityAssessor;
use stackpick_classify::ensemble::{Ensemble, Policy};
use stackpick_classify::statics::StaticsAssessor;
use stackpick_classify::twin::TwinAssessor;

/// Names accepted by `--assessor`.
pub const NAMES: &[&str] = &["cnn", "statics", "twin", "ensemble"];

/// The `--policy` option: `unanimous` or `mean:THRESHOLD`.
pub fn parse_policy(s: &str) -> Result<Policy> {
    if s == "unanimous" {
        return Ok(Policy::Unanimous);
    }
    if let Some(t) = s.strip_prefix("mean:") {
        let threshold: f64 = t.parse()?;
        anyhow::ensure!(
            (0.0..=1.0).contains(&threshold),
            "threshold must be in [0, 1]"
        );
        return Ok(Policy::Mean { threshold });
    }
    bail!("unknown policy {s:?}: use `unanimous` or `mean:0.5`")
}

/// Makes the assessor `name`; `members` and `policy` configure the ensemble.
pub fn make(
    name: &str,
    model: Option<&Path>,
    members: &[String],
    policy: Policy,
) -> Result<Box<dyn StabilityAssessor>> {
    Ok(match name {
        "statics" => Box::new(StaticsAssessor::default()),
        "twin" => Box::new(TwinAssessor::default()),
        "cnn" => Box::new(crate::cnn::load(model)?),
        "ensemble" => {
            let mut parts = Vec::new();
            for m in members {
                if m == "ensemble" {
                    bail!("an ensemble cannot contain itself");
                }
                parts.push(make(m, model, &[], policy)?);
            }
            anyhow::ensure!(!parts.is_empty(), "the ensemble needs at least one member");
            Box::new(Ensemble::new(parts, policy))
        }
        other => bail!("unknown assessor {other:?}; choose one of {NAMES:?}"),
    })
}
