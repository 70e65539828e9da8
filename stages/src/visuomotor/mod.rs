//! The visuomotor family (`specs/visuomotor.md`, seed 001): the stage kinds `pick_sim`,
//! `train_vaegan`, `encode`, `train_motor`, `train_rl_sampler` and `evaluate_policy`, the figures
//! `vaegan_figures` (reconstructions per checkpoint) and `success_figure` (success rates per
//! policy; the GAN variants' loss curves are a `training_curves` stage over their logs), and the
//! artifacts `demos`, `latents` and `success`. The simulator itself lives in the `visuomotor`
//! crate; these files are the adapters to tables.

pub mod demos;
pub mod evaluate_policy;
pub mod motor;
pub mod pick_sim;
pub mod rl_sampler;
pub mod success_figure;
pub mod train_vaegan;
pub mod vaegan_figures;

/// What the visuomotor kinds' tests share: running a kind, and a small trained pipeline.
#[cfg(test)]
pub(crate) mod testing {
    use engine::{Artifact, Context, Outputs, StageError};
    use serde_json::json;

    pub fn run(
        kind: &str,
        params: serde_json::Value,
        inputs: Vec<(&str, Artifact)>,
    ) -> Result<Outputs, StageError> {
        let registry = crate::registry();
        let stage = registry.get(kind).unwrap();
        let resolved = stage.resolve(&params).unwrap();
        let inputs = inputs.into_iter().map(|(k, v)| (k.to_string(), v));
        stage.run(&resolved, &Context::for_test(inputs, 7))
    }

    /// Demos, a VAE-GAN trained 2 iterations on them, and their latents.
    pub fn pipeline() -> (Artifact, Artifact, Artifact) {
        let demos = run(
            "pick_sim",
            json!({"tasks": ["pick", "push"], "objects": ["box"], "colours": ["blue"],
            "demos_per_pair": 1, "resolution": 32, "disturbed": 0.0}),
            vec![],
        )
        .unwrap()
        .remove("demos")
        .unwrap();
        let vaegan = run(
            "train_vaegan",
            json!({"gan": "acgan", "width": 0.25, "latent": 6, "iterations": 2, "batch_size": 4}),
            vec![("demos", demos.clone())],
        )
        .unwrap()
        .remove("checkpoint")
        .unwrap();
        let latents = run(
            "encode",
            json!({}),
            vec![("checkpoint", vaegan.clone()), ("demos", demos.clone())],
        )
        .unwrap()
        .remove("latents")
        .unwrap();
        (demos, vaegan, latents)
    }
}
