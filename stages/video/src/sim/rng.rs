//! The random streams of one sequence: ChaCha8 (a counter-based generator) keyed by blake3 over
//! (stage seed, split, sequence id, purpose), so that a sequence depends on nothing but these,
//! whatever the thread that simulates it or the sequences simulated beside it.

use super::Split;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is used for; each purpose has its own stream so that, for example, a change
/// of the noise level leaves the scenes and the pushes as they were.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Purpose {
    /// Objects, their sizes, masses, frictions, colors; the table's texture.
    Scene,
    /// The pushing policy's choices.
    Policy,
    /// The sensor noise of every frame.
    Noise,
}

impl Purpose {
    fn name(self) -> &'static str {
        match self {
            Purpose::Scene => "scene",
            Purpose::Policy => "policy",
            Purpose::Noise => "noise",
        }
    }
}

/// The generator of `purpose` for sequence `seq_id` of `split` under stage seed `seed`.
pub(crate) fn stream(seed: u64, split: Split, seq_id: u32, purpose: Purpose) -> ChaCha8Rng {
    let mut h = blake3::Hasher::new();
    h.update(b"push_sim\0");
    h.update(&seed.to_le_bytes());
    h.update(split.name().as_bytes());
    h.update(b"\0");
    h.update(&seq_id.to_le_bytes());
    h.update(purpose.name().as_bytes());
    ChaCha8Rng::from_seed(*h.finalize().as_bytes())
}
