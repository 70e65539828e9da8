//! The stage kinds, one per file, and the registry that lists them. The domain code they wrap
//! lives in the crates beside this one (`geometry`, `grasp`, `gan`).

pub mod artifacts;
pub mod compare;
pub mod components;
pub mod csg_prior;
pub mod ferrari_canny;
pub mod figure;
pub mod fonts;
pub mod grasp_quality;
pub mod histogram;
pub mod load_meshes;
pub mod pg_finetune;
pub mod quality;
pub mod remesh;
pub mod render;
pub mod sample;
mod series;
pub mod summary;
pub mod thin_objects;
pub mod train_gan;
pub mod training_curves;
pub mod voxelize;

use engine::Registry;

/// Every stage kind, in one table. Adding a kind adds one line here.
pub fn registry() -> Registry {
    let mut r = Registry::default();
    r.register::<ferrari_canny::FerrariCanny>();
    r.register::<grasp_quality::GraspQuality>();
    r.register::<compare::Compare>();
    r.register::<components::Components>();
    r.register::<csg_prior::CsgPrior>();
    r.register::<histogram::Histogram>();
    r.register::<load_meshes::LoadMeshes>();
    r.register::<remesh::Remesh>();
    r.register::<render::Render>();
    r.register::<pg_finetune::PgFinetune>();
    r.register::<sample::Sample>();
    r.register::<train_gan::TrainGan>();
    r.register::<summary::Summary>();
    r.register::<thin_objects::ThinObjects>();
    r.register::<training_curves::TrainingCurves>();
    r.register::<voxelize::Voxelize>();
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
    r.register::<testing::Text>();
}
