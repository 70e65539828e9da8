//! The random streams of one episode, as push_sim keys its sequences: ChaCha8 keyed by blake3
//! over (stage seed, episode id, attempt, purpose), so that an episode depends on nothing but
//! these, whatever thread runs it.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// What a stream is used for; each has its own, so that, for example, a change of the sensor
/// noise leaves the scenes and the expert's motions as they were.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Purpose {
    /// The objects, their poses, the table's texture, the arm's start, a push's direction.
    Scene,
    /// The expert's noise.
    Expert,
    /// The sensor noise of every frame.
    Noise,
    /// Whether a demonstration is disturbed.
    Condition,
    /// How a disturbance acts.
    Disturbance,
    /// The RL sampling module's decisions.
    Sampler,
}

impl Purpose {
    fn name(self) -> &'static str {
        match self {
            Purpose::Scene => "scene",
            Purpose::Expert => "expert",
            Purpose::Noise => "noise",
            Purpose::Condition => "condition",
            Purpose::Disturbance => "disturbance",
            Purpose::Sampler => "sampler",
        }
    }
}

/// Which episode: the stage seed, the episode's id and the attempt (a demonstration the expert
/// failed is drawn again under the next attempt).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct EpisodeKey {
    pub seed: u64,
    pub id: u32,
    pub attempt: u32,
}

impl EpisodeKey {
    /// The generator of `purpose` for this episode.
    pub fn stream(&self, purpose: Purpose) -> ChaCha8Rng {
        let mut h = blake3::Hasher::new();
        h.update(b"pick_sim\0");
        h.update(&self.seed.to_le_bytes());
        h.update(&self.id.to_le_bytes());
        h.update(&self.attempt.to_le_bytes());
        h.update(purpose.name().as_bytes());
        ChaCha8Rng::from_seed(*h.finalize().as_bytes())
    }
}
