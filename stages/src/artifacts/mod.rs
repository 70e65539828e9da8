//! The artifact types of DESIGN.md ("Artifacts"), as ports name them, and the conversions
//! between their Arrow tables and the domain types (one submodule per artifact).

pub mod contacts;
pub mod grasps;
pub mod log;
pub mod meshes;
pub mod scores;
mod triples;
pub mod voxels;

use engine::{ArtifactType, Form};

const fn table(name: &'static str) -> ArtifactType {
    ArtifactType { name, form: Form::Table, version: 1 }
}

pub const VOXELS: ArtifactType = table("voxels");
pub const MESHES: ArtifactType = table("meshes");
pub const CONTACTS: ArtifactType = table("contacts");
pub const SCORES: ArtifactType = table("scores");
pub const GRASPS: ArtifactType = table("grasps");
pub const LOG: ArtifactType = table("log");
pub const BINS: ArtifactType = table("bins");
pub const SUMMARY: ArtifactType = table("summary");
/// What `compare` writes: one row per replicate and one pooled row per group.
pub const COMPARISON: ArtifactType = table("comparison");
pub const CHECKPOINT: ArtifactType =
    ArtifactType { name: "checkpoint", form: Form::File { extension: "safetensors" }, version: 1 };
pub const FIGURE: ArtifactType =
    ArtifactType { name: "figure", form: Form::File { extension: "png" }, version: 1 };
pub const SVG: ArtifactType =
    ArtifactType { name: "svg", form: Form::File { extension: "svg" }, version: 1 };
/// An animated GIF (`video_figures`).
pub const GIF: ArtifactType =
    ArtifactType { name: "gif", form: Form::File { extension: "gif" }, version: 1 };
