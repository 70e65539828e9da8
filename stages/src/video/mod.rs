//! The video-prediction family (`specs/video.md`, seed 003): the stage kinds `push_sim`,
//! `train_video_gan`, `predict_video`, `video_metrics` and `video_figures` and the artifacts
//! `frames`, `predictions` and `metrics`. The simulator and the
//! metrics themselves live in the `video` crate; these files are the adapters to tables.

pub mod frames;
pub mod metrics;
pub mod predict_video;
pub mod predictions;
pub mod push_sim;
pub mod train_video_gan;
pub mod video_figures;
pub mod video_metrics;

use std::collections::BTreeMap;

use engine::{Context, StageError};
use video::model::data::{Sequence, Sequences};

use frames::FramesView;

/// The frames table at `port` as whole sequences (every frame 0…len − 1 of each `seq_id`, all
/// of one length), in `seq_id` order.
pub(crate) fn sequences(ctx: &Context, port: &str) -> Result<Sequences, StageError> {
    let view = FramesView::new(ctx.table(port)?)
        .map_err(|e| StageError::bad_input(port, e.to_string()))?;
    to_sequences(&view).map_err(|e| StageError::bad_input(port, e))
}

/// [`sequences`] of a read table.
pub(crate) fn to_sequences(view: &FramesView) -> Result<Sequences, String> {
    let mut rows: BTreeMap<u32, Vec<(u16, usize)>> = BTreeMap::new();
    for row in 0..view.len() {
        rows.entry(view.seq_id(row)).or_default().push((view.t(row), row));
    }
    if rows.is_empty() {
        return Err("the table has no frames".into());
    }
    let mut out = Vec::with_capacity(rows.len());
    let mut len = None;
    for (seq_id, mut frames) in rows {
        frames.sort_unstable();
        if let Some((k, _)) = frames.iter().enumerate().find(|(k, (t, _))| *t as usize != *k) {
            return Err(format!(
                "sequence {seq_id} has no frame t = {k}: sequences must hold every frame from 0"
            ));
        }
        if *len.get_or_insert(frames.len()) != frames.len() {
            return Err(format!(
                "sequence {seq_id} has {} frames, the first has {}: all must be of one length",
                frames.len(),
                len.unwrap_or(0)
            ));
        }
        let mut images = Vec::with_capacity(frames.len() * view.resolution * view.resolution * 3);
        for &(_, row) in &frames {
            images.extend_from_slice(view.image(row));
        }
        out.push(Sequence {
            seq_id,
            images,
            states: frames.iter().map(|&(_, r)| view.state(r)).collect(),
            actions: frames.iter().map(|&(_, r)| view.action(r)).collect(),
        });
    }
    Sequences::new(view.resolution, out)
}
