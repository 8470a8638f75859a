//! Loading the CNN assessor for the command line, and keeping evaluation off its training data.

use std::path::Path;

use anyhow::{Result, bail};
use stackpick_classify::cnn::{CnnAssessor, default_model_path, read_card};

use crate::commands::eval::AssessorOpts;

/// Loads the CNN from `model` (default: the committed model), one intra-op thread per session
/// (the caller runs assessments in parallel).
pub fn load(model: Option<&Path>) -> Result<CnnAssessor> {
    let path = model
        .map(Path::to_path_buf)
        .unwrap_or_else(default_model_path);
    Ok(CnnAssessor::load(&path, 1)?)
}

/// Refuses an evaluation seed that the CNN (alone or in an ensemble) was trained on.
pub fn refuse_training_seed(assessor: &str, opts: &AssessorOpts, seed: u64) -> Result<()> {
    let uses_cnn =
        assessor == "cnn" || (assessor == "ensemble" && opts.members.iter().any(|m| m == "cnn"));
    if !uses_cnn {
        return Ok(());
    }
    let path = opts.model.clone().unwrap_or_else(default_model_path);
    if let Ok(card) = read_card(&path)
        && card.dataset_seed == seed
    {
        bail!(
            "seed {seed} generated the CNN's training data ({}); evaluate on another seed",
            path.display()
        );
    }
    Ok(())
}
