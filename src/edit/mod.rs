//! Editing trained scenes: select Gaussians (by instance id or feature similarity), delete,
//! isolate, extract, copy-paste with a rigid transform (SH rotated too), place on a surface, and
//! undo/redo. Everything here is CPU work on [`GaussianCloud`](crate::model::GaussianCloud) and
//! keeps every per-Gaussian array (SH, extra channels, passthrough properties) aligned.
//!
//! - [`selection`]: [`Selection`], instance ids and feature channels per mask level.
//! - [`ops`]: [`RigidTransform`] and the pure edit operations.
//! - [`sh_rotation`]: rotation of SH bands 1..3 in the renderer's basis.
//! - [`history`]: [`EditHistory`], undo/redo over a base cloud.
//! - [`raycast`]: rays against the Gaussians as ellipsoids ([`GaussianBvh`]), "place on surface".
//! - [`names`]: object names saved beside a model (`X.names.json`).

pub mod history;
pub mod names;
pub mod ops;
pub mod raycast;
pub mod selection;
pub mod sh_rotation;

pub use history::{Edit, EditHistory};
pub use ops::RigidTransform;
pub use raycast::{GaussianBvh, Hit, RaycastOptions};
pub use selection::{feature_offset, instance_ids, instance_property, present_levels, set_instance_ids, Selection};

use crate::scene::MaskLevel;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EditError {
    #[error("no {property} property: the model has no {}-level instance ids{}", level_name(*.level), levels_note(.present))]
    NoInstanceIds { level: MaskLevel, property: &'static str, present: Vec<MaskLevel> },
    #[error("no Gaussians with {}-level instance id {} ({property}); available ids: {available}", level_name(*.level), list(.missing))]
    UnknownIds { level: MaskLevel, property: &'static str, missing: Vec<u32>, available: String },
    #[error("no {}-level features: the model has {channels} feature channels (obj_dc_*)", level_name(*.level))]
    NoFeatures { level: MaskLevel, channels: usize },
    #[error("selection index {index} is out of range for {len} Gaussians")]
    OutOfRange { index: usize, len: usize },
    #[error("invalid transform: {0}")]
    BadTransform(String),
    #[error("invalid colour: {0}")]
    BadColour(String),
    #[error("the clouds cannot be joined: {0}")]
    Layout(String),
    #[error("nothing to {0}: the selection holds no opaque Gaussians")]
    NothingOpaque(&'static str),
}

/// `object`, `fine`, `coarse`: the spelling of `--level`.
pub fn level_name(level: MaskLevel) -> &'static str {
    match level {
        MaskLevel::Object => "object",
        MaskLevel::Fine => "fine",
        MaskLevel::Coarse => "coarse",
    }
}

fn levels_note(present: &[MaskLevel]) -> String {
    if present.is_empty() {
        " (it has no instance ids at all; train with masks, or pass a file written by `unilift train`)".into()
    } else {
        format!(" (levels present: {})", present.iter().map(|&l| level_name(l)).collect::<Vec<_>>().join(", "))
    }
}

fn list(ids: &[u32]) -> String {
    ids.iter().map(u32::to_string).collect::<Vec<_>>().join(", ")
}
