//! Sequences as the video models train on them, and the clips drawn from them.
//!
//! A clip of `len` frames starting at raw frame `t0` with `frame_step` s holds the raw frames
//! t0, t0 + s, …, t0 + (len − 1)·s. Its state-actions (see [`super`]) pair frame j's state with
//! the action of raw frame t_j + s − 1: the commanded pose of raw frame t_j + s, where the next
//! clip frame is. A jump of s raw frames is thus one action, to the pose the arm is at after it.

use candle_core::{Device, Result, Tensor};
use rand::Rng;

use super::{Clip, STATE};

/// One sequence of frames with the arm's states and actions.
#[derive(Clone, Debug, PartialEq)]
pub struct Sequence {
    pub seq_id: u32,
    /// `len · H · W · 3` bytes, RGB, row-major HWC per frame.
    pub images: Vec<u8>,
    pub states: Vec<[f32; 5]>,
    pub actions: Vec<[f32; 5]>,
}

impl Sequence {
    pub fn len(&self) -> usize {
        self.states.len()
    }

    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }
}

/// The training or test sequences, all of one length and resolution.
#[derive(Clone, Debug)]
pub struct Sequences {
    pub resolution: usize,
    pub sequences: Vec<Sequence>,
}

/// Where a clip starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ClipStart {
    /// Index into [`Sequences::sequences`].
    pub index: usize,
    pub t0: usize,
}

impl Sequences {
    pub fn new(resolution: usize, sequences: Vec<Sequence>) -> std::result::Result<Self, String> {
        let frame = resolution * resolution * 3;
        for s in &sequences {
            if s.actions.len() != s.len() || s.images.len() != s.len() * frame {
                return Err(format!(
                    "sequence {} has {} states, {} actions and {} image bytes ({} a frame expected)",
                    s.seq_id,
                    s.len(),
                    s.actions.len(),
                    s.images.len(),
                    frame
                ));
            }
        }
        Ok(Self { resolution, sequences })
    }

    /// The frames of the shortest sequence.
    pub fn min_len(&self) -> usize {
        self.sequences.iter().map(Sequence::len).min().unwrap_or(0)
    }

    /// The (N, len, 3, H, W) frames and (N, len, 10) state-actions of the clips at `starts`.
    pub fn clips(
        &self,
        starts: &[ClipStart],
        len: usize,
        frame_step: usize,
        device: &Device,
    ) -> Result<Clip> {
        let r = self.resolution;
        let px = r * r;
        let mut frames = Vec::with_capacity(starts.len() * len * 3 * px);
        let mut sa = Vec::with_capacity(starts.len() * len * 2 * STATE);
        for s in starts {
            let seq = &self.sequences[s.index];
            for j in 0..len {
                let t = s.t0 + j * frame_step;
                let image = &seq.images[t * px * 3..(t + 1) * px * 3];
                for c in 0..3 {
                    frames.extend(image[c..].iter().step_by(3).map(|&v| to_unit(v)));
                }
                sa.extend_from_slice(&seq.states[t]);
                let a = t + frame_step - 1;
                sa.extend_from_slice(seq.actions.get(a).unwrap_or(&[0.0; 5]));
            }
        }
        let n = starts.len();
        Ok(Clip {
            frames: Tensor::from_vec(frames, (n, len, 3, r, r), device)?,
            state_actions: Tensor::from_vec(sa, (n, len, 2 * STATE), device)?,
        })
    }

    /// `m` clip starts for training, drawn from `rng`: a sequence uniformly, then a start
    /// uniformly among `first, first + frame_step, …` that leave room for `len` frames
    /// (`first` is 0 for the multi-frame models; the single-frame model's pairs start at raw
    /// frames 6, 8, …, 18 with `first` 6, `last` 18).
    pub fn draw(&self, rng: &mut impl Rng, m: usize, starts: &[usize]) -> Vec<ClipStart> {
        (0..m)
            .map(|_| ClipStart {
                index: rng.random_range(0..self.sequences.len()),
                t0: starts[rng.random_range(0..starts.len())],
            })
            .collect()
    }
}

/// An 8-bit level as a value in [−1, 1].
pub fn to_unit(v: u8) -> f32 {
    v as f32 / 127.5 - 1.0
}

/// A value in [−1, 1] as an 8-bit level (rounded, clamped).
pub fn to_level(v: f32) -> u8 {
    ((v + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8
}

/// (3, H, W) values in [−1, 1] as H·W·3 bytes, HWC.
pub fn to_image(chw: &[f32], h: usize, w: usize) -> Vec<u8> {
    let px = h * w;
    let mut out = vec![0u8; px * 3];
    for c in 0..3 {
        for (i, &v) in chw[c * px..(c + 1) * px].iter().enumerate() {
            out[i * 3 + c] = to_level(v);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seq(id: u32, len: usize, r: usize) -> Sequence {
        let images = (0..len * r * r * 3).map(|i| (i * 7 % 256) as u8).collect();
        let states = (0..len).map(|t| [t as f32, 0.0, 0.0, 0.0, 0.0]).collect();
        let actions = (0..len).map(|t| [t as f32 + 1.0, 1.0, 0.0, 0.0, 0.0]).collect();
        Sequence { seq_id: id, images, states, actions }
    }

    #[test]
    fn a_clip_holds_its_frames_channels_first_and_the_actions_of_its_jumps() {
        let r = 2;
        let data = Sequences::new(r, vec![seq(0, 10, r), seq(1, 10, r)]).unwrap();
        let clip = data.clips(&[ClipStart { index: 1, t0: 3 }], 3, 2, &Device::Cpu).unwrap();
        assert_eq!(clip.frames.dims(), [1, 3, 3, 2, 2]);
        let f = clip.frames.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let images = &data.sequences[1].images;
        // Frame j = 1 is raw frame 5; channel 2, pixel (1, 0) is byte (5·4 + 2)·3 + 2.
        let got = f[(3 + 2) * 4 + 2];
        assert_eq!(to_level(got), images[(5 * 4 + 2) * 3 + 2]);
        let sa = clip.state_actions.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // Frame 1 (raw 5): state 5, the action of raw frame 6 (pose of raw frame 7 = frame 2).
        assert_eq!(&sa[10..12], &[5.0, 0.0]);
        assert_eq!(&sa[15..17], &[7.0, 1.0]);
        // The last frame (raw 7) carries the action of raw 8.
        assert_eq!(sa[25], 9.0);
    }

    #[test]
    fn levels_survive_the_round_trip() {
        for v in 0..=255u8 {
            assert_eq!(to_level(to_unit(v)), v);
        }
        let chw = [-1.0, 1.0, 0.0, 2.0, -2.0, 0.5];
        assert_eq!(to_image(&chw, 1, 2), [0, 128, 0, 255, 255, 191]);
    }

    #[test]
    fn ragged_sequences_are_refused() {
        let mut s = seq(4, 3, 2);
        s.actions.pop();
        let e = Sequences::new(2, vec![s]).unwrap_err();
        assert!(e.contains("sequence 4 has 3 states, 2 actions"), "{e}");
    }
}
