//! The adversarial terms of each GAN variant, per discriminator head, on top of the auxiliary
//! classifier (class 0 = fake, classes 1… the true object and colour).
//!
//! With the realness score `s = realness(object logits) + realness(colour logits)` (the log-odds
//! of a real class against fake) and, for every variant but `acgan` and `dragan`, the class
//! cross-entropy of real frames over the real classes in D's loss and of fakes in G's:
//!
//! | variant | D minimizes | G minimizes |
//! |---|---|---|
//! | `acgan` | CE(real → its classes) + CE(fake → 0) | CE(fake → true classes) |
//! | `sngan`, `sagan` | relu(1 − s_real) + relu(1 + s_fake) | −s_fake |
//! | `wgan_gp` | s_fake − s_real + λ_gp·GP(s, interpolates) | −s_fake |
//! | `dragan` | acgan's + λ_gp·GP(s, real + 0.5·std·U[0, 1]) | acgan's |
//! | `cramer` | −(f(real) − f(fake)) + λ_gp·GP(f, interpolates) | f(real) − f(fake) |
//! | `fisher` | −L_F (see below) | −s_fake |
//!
//! (means over the batch). Cramér (Bellemare et al. 2017): `f(x) = ‖h(x) − h(x'_g)‖ − ‖h(x)‖`
//! with h D's trunk features, x_g the reconstructions and x'_g the prior samples. Fisher
//! (Mroueh & Sercu 2017): `L_F = E_P s − E_Q s + λ(1 − Ω) − ρ/2·(1 − Ω)²`,
//! `Ω = ½(E_P s² + E_Q s²)`, and after each D step `λ ← λ − ρ(1 − Ω)` (ρ = 1e-6, the paper's).
//! GP is [`crate::model::penalty::gradient_penalty`], the first-order estimate, with λ_gp = 10
//! and h = 1e-2. Fakes are the reconstructions and prior samples, half weight each where D
//! sees them separately.

use candle_core::{DType, Result, Tensor};
use candle_nn::loss::cross_entropy;

use super::layers::Pass;
use super::nets::{realness, Discriminator, Judgement};
use super::{Batch, Gan};
use crate::model::penalty::gradient_penalty;

/// λ_gp of the penalty variants.
pub const GP_WEIGHT: f64 = 10.0;
/// The step of the penalty's central difference (f32).
pub const GP_STEP: f64 = 1e-2;
/// ρ of the Fisher GAN's augmented Lagrangian.
pub const FISHER_RHO: f64 = 1e-6;

/// What the D step of one head needs: the real frames and the two fakes (reconstructions,
/// prior samples), detached.
pub struct HeadBatch<'a> {
    pub head: usize,
    pub real: &'a Tensor,
    pub reconstructed: &'a Tensor,
    pub sampled: &'a Tensor,
}

fn score(j: &Judgement) -> Result<Tensor> {
    realness(&j.objects)? + realness(&j.colours)?
}

/// The class cross-entropy over the real classes only (logits[1..] against classes from 0).
pub fn real_classes(j: &Judgement, b: &Batch) -> Result<Tensor> {
    let tail = |t: &Tensor| t.narrow(1, 1, t.dim(1)? - 1);
    cross_entropy(&tail(&j.objects)?, &b.objects)? + cross_entropy(&tail(&j.colours)?, &b.colours)?
}

/// The classes shifted past the fake class 0.
fn shifted(classes: &Tensor) -> Result<Tensor> {
    (classes.to_dtype(DType::F32)? + 1.0)?.to_dtype(DType::U32)
}

fn true_classes(j: &Judgement, b: &Batch) -> Result<Tensor> {
    cross_entropy(&j.objects, &shifted(&b.objects)?)?
        + cross_entropy(&j.colours, &shifted(&b.colours)?)?
}

fn fake_class(j: &Judgement) -> Result<Tensor> {
    let zero = Tensor::zeros(j.objects.dim(0)?, DType::U32, j.objects.device())?;
    cross_entropy(&j.objects, &zero)? + cross_entropy(&j.colours, &zero)?
}

/// Per-sample interpolates `ε·a + (1 − ε)·b` with ε ~ U[0, 1] from `rng`.
fn interpolates(a: &Tensor, b: &Tensor, rng: &mut rand_chacha::ChaCha8Rng) -> Result<Tensor> {
    use rand::Rng;
    let n = a.dim(0)?;
    let eps: Vec<f32> = (0..n).map(|_| rng.random::<f32>()).collect();
    let eps = Tensor::from_vec(eps, (n, 1, 1, 1), a.device())?.to_dtype(a.dtype())?;
    a.broadcast_mul(&eps)? + b.broadcast_mul(&eps.affine(-1.0, 1.0)?)?
}

/// Cramér's critic f(x) = ‖h(x) − h(x'_g)‖ − ‖h(x)‖ per sample, h the flattened trunk features.
fn cramer(
    d: &mut Discriminator,
    x: &Tensor,
    other: &Tensor,
    head: usize,
    pass: Pass,
) -> Result<Tensor> {
    let hx = d.forward(x, head, pass)?.features.flatten_from(1)?;
    let ho = d.forward(other, head, pass)?.features.flatten_from(1)?;
    let norm = |t: Tensor| (t.sqr()?.sum(1)? + 1e-12)?.sqrt();
    norm((&hx - ho)?)? - norm(hx)?
}

/// The D loss of one head, and Fisher's Ω − 1 for the multiplier's update (0 otherwise).
pub fn discriminator_loss(
    gan: Gan,
    d: &mut Discriminator,
    hb: &HeadBatch,
    b: &Batch,
    multiplier: f64,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Result<(Tensor, f64)> {
    let pass = Pass::TRAIN;
    let head = hb.head;
    let both = Tensor::cat(&[hb.reconstructed, hb.sampled], 0)?;
    match gan {
        Gan::Acgan | Gan::Dragan => {
            let r = d.forward(hb.real, head, pass)?;
            let mut loss = (true_classes(&r, b)?
                + (fake_class(&d.forward(hb.reconstructed, head, pass)?)? * 0.5)?
                + (fake_class(&d.forward(hb.sampled, head, pass)?)? * 0.5)?)?;
            if gan == Gan::Dragan {
                use rand::Rng;
                let std = hb.real.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                let mean = std.iter().sum::<f64>() / std.len() as f64;
                let sd = (std.iter().map(|v| (v - mean).powi(2)).sum::<f64>()
                    / (std.len() - 1).max(1) as f64)
                    .sqrt();
                let noise: Vec<f32> =
                    (0..hb.real.elem_count()).map(|_| rng.random::<f32>()).collect();
                let noise = Tensor::from_vec(noise, hb.real.shape(), hb.real.device())?
                    .to_dtype(hb.real.dtype())?;
                let points = (hb.real + (noise * (0.5 * sd))?)?;
                let mut critic = |x: &Tensor| score(&d.forward(x, head, pass)?);
                loss = (loss + (gradient_penalty(&mut critic, &points, GP_STEP)? * GP_WEIGHT)?)?;
            }
            Ok((loss, 0.0))
        }
        Gan::Sngan | Gan::Sagan => {
            let r = d.forward(hb.real, head, pass)?;
            let f = d.forward(&both, head, pass)?;
            let loss = (score(&r)?.affine(-1.0, 1.0)?.relu()?.mean_all()?
                + (score(&f)? + 1.0)?.relu()?.mean_all()?
                + real_classes(&r, b)?)?;
            Ok((loss, 0.0))
        }
        Gan::WganGp => {
            let r = d.forward(hb.real, head, pass)?;
            let f = d.forward(&both, head, pass)?;
            let points = interpolates(hb.real, hb.reconstructed, rng)?;
            let mut critic = |x: &Tensor| score(&d.forward(x, head, pass)?);
            let gp = gradient_penalty(&mut critic, &points, GP_STEP)?;
            let loss = ((score(&f)?.mean_all()? - score(&r)?.mean_all()?)?
                + real_classes(&r, b)?
                + (gp * GP_WEIGHT)?)?;
            Ok((loss, 0.0))
        }
        Gan::Cramer => {
            let r = d.forward(hb.real, head, pass)?;
            let f_real = cramer(d, hb.real, hb.sampled, head, pass)?.mean_all()?;
            let f_fake = cramer(d, hb.reconstructed, hb.sampled, head, pass)?.mean_all()?;
            let points = interpolates(hb.real, hb.reconstructed, rng)?;
            let sampled = hb.sampled.clone();
            let mut critic = |x: &Tensor| cramer(d, x, &sampled, head, pass);
            let gp = gradient_penalty(&mut critic, &points, GP_STEP)?;
            let loss = ((f_fake - f_real)? + real_classes(&r, b)? + (gp * GP_WEIGHT)?)?;
            Ok((loss, 0.0))
        }
        Gan::Fisher => {
            let r = d.forward(hb.real, head, pass)?;
            let f = d.forward(&both, head, pass)?;
            let (sr, sf) = (score(&r)?, score(&f)?);
            let omega = ((sr.sqr()?.mean_all()? + sf.sqr()?.mean_all()?)? * 0.5)?;
            let gap = omega.affine(-1.0, 1.0)?; // 1 − Ω
            let lf = ((sr.mean_all()? - sf.mean_all()?)? + (&gap * multiplier)?
                - (gap.sqr()? * (FISHER_RHO / 2.0))?)?;
            let gap_value = gap.to_dtype(DType::F64)?.to_scalar::<f64>()?;
            Ok(((lf.neg()? + real_classes(&r, b)?)?, gap_value))
        }
    }
}

/// The adversarial term of G's loss for one head and one kind of fake (`fake`), with the
/// other fake (`other`, for Cramér's critic) and the real frames; D is frozen
/// ([`Pass::FROZEN`]): the E/G step updates E and G only.
pub fn generator_loss(
    gan: Gan,
    d: &mut Discriminator,
    head: usize,
    fake: &Tensor,
    other: &Tensor,
    real: &Tensor,
    b: &Batch,
) -> Result<(Tensor, Judgement)> {
    let pass = Pass::FROZEN;
    let j = d.forward(fake, head, pass)?;
    let loss = match gan {
        Gan::Acgan | Gan::Dragan => true_classes(&j, b)?,
        Gan::Sngan | Gan::Sagan | Gan::WganGp | Gan::Fisher => {
            (score(&j)?.mean_all()?.neg()? + real_classes(&j, b)?)?
        }
        Gan::Cramer => {
            let f_real = cramer(d, real, &other.detach(), head, pass)?.mean_all()?;
            let f_fake = cramer(d, fake, other, head, pass)?.mean_all()?;
            ((f_real - f_fake)? + real_classes(&j, b)?)?
        }
    };
    Ok((loss, j))
}
