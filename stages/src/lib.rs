//! The stage kinds, one per file, grouped in one folder per model family (`gan/`,
//! `geometry/`, `video/`, `visuomotor/`), and the registry that lists them. What several
//! families use stays at the top: the artifact tables (`artifacts/`), the evaluation kinds
//! (`histogram`, `summary`, `compare`, with `series`, `figure`, `sheet` and `fonts`), the training kinds'
//! engine side (`training`) and the test kinds. A family never imports another family's stage
//! files for shared machinery; the domain code lives in the crates beside this one (`geometry`,
//! `grasp`, `train`, `gan`, `video`, `visuomotor`).

pub mod artifacts;
pub mod compare;
pub mod figure;
pub mod fonts;
pub mod gan;
pub mod geometry;
pub mod histogram;
mod series;
pub mod sheet;
pub mod summary;
pub mod training;
pub mod training_curves;
pub mod video;
pub mod visuomotor;

use engine::Registry;

/// Every stage kind, in one table. Adding a kind adds one line here.
pub fn registry() -> Registry {
    let mut r = Registry::default();
    r.register::<compare::Compare>();
    r.register::<geometry::ferrari_canny::FerrariCanny>();
    r.register::<geometry::grasp_quality::GraspQuality>();
    r.register::<geometry::components::Components>();
    r.register::<geometry::csg_prior::CsgPrior>();
    r.register::<histogram::Histogram>();
    r.register::<geometry::load_meshes::LoadMeshes>();
    r.register::<geometry::remesh::Remesh>();
    r.register::<geometry::render::Render>();
    r.register::<gan::pg_finetune::PgFinetune>();
    r.register::<gan::sample::Sample>();
    r.register::<gan::train_gan::TrainGan>();
    r.register::<summary::Summary>();
    r.register::<training_curves::TrainingCurves>();
    r.register::<geometry::thin_objects::ThinObjects>();
    r.register::<geometry::voxelize::Voxelize>();
    r.register::<video::push_sim::PushSim>();
    r.register::<video::predict_video::PredictVideo>();
    r.register::<video::train_video_gan::TrainVideoGan>();
    r.register::<video::video_figures::VideoFigures>();
    r.register::<video::video_metrics::VideoMetrics>();
    r.register::<visuomotor::pick_sim::PickSim>();
    r.register::<visuomotor::train_vaegan::TrainVaeGan>();
    r.register::<visuomotor::motor::Encode>();
    r.register::<visuomotor::motor::TrainMotor>();
    r.register::<visuomotor::rl_sampler::TrainRlSampler>();
    r.register::<visuomotor::evaluate_policy::EvaluatePolicy>();
    r.register::<visuomotor::vaegan_figures::VaeGanFigures>();
    r.register::<visuomotor::success_figure::SuccessFigure>();
    #[cfg(feature = "test-stages")]
    test_kinds(&mut r);
    r
}

#[cfg(feature = "test-stages")]
pub mod testing;

#[cfg(feature = "test-stages")]
fn test_kinds(r: &mut Registry) {
    r.register::<testing::Constant>();
    r.register::<testing::Add>();
    r.register::<testing::Sum>();
    r.register::<testing::Fail>();
    r.register::<testing::Sleep>();
    r.register::<testing::Meet>();
    r.register::<testing::Text>();
    r.register::<testing::Noise>();
}
