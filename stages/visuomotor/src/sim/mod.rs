//! `pick_sim` (`specs/visuomotor.md`, "Data"): filled in by its issue.
