//! `navbox merge`: the shards of a campaign of any kind joined into the campaign's output.
//! The kind-independent checks and the mc merge are in [`crate::mc`], the sweep's in
//! [`crate::jssweep`]; this module only dispatches, so neither imports the other.

use crate::mc::{MergeError, merge_mc, read_shard_files};
use serde_json::Value;
use std::path::PathBuf;

/// A merged campaign, by kind.
pub enum Merged {
    /// The `mc.json`.
    Mc(Value),
    /// The sweep's report (`js-sweep.json`, and its table and plot).
    JsSweep(Box<crate::jssweep::GridReport>),
}

/// Merges the shards' campaign files (files or directories holding one) into one
/// campaign's, of the kind the files say (`campaign.kind`; a mix is refused): see
/// [`merge_mc`] and [`crate::jssweep::merge`].
pub fn merge(inputs: &[PathBuf]) -> anyhow::Result<Merged> {
    let files = read_shard_files(inputs)?;
    match files[0].json["campaign"]["kind"].as_str() {
        Some("js-sweep") => Ok(Merged::JsSweep(Box::new(crate::jssweep::merge(&files)?))),
        // mc.json of before `kind` was written is an mc.json too.
        Some("mc") | None => Ok(Merged::Mc(merge_mc(&files)?)),
        Some(k) => Err(MergeError::File {
            file: files[0].name.clone(),
            problem: format!("campaign kind {k:?}: not mergeable"),
        }
        .into()),
    }
}
