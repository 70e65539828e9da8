//! Network pieces of the visuomotor models beyond what `train` has: the layer-normalized LSTM
//! cell of the motor network, the mixture density network's likelihood, spectral normalization
//! and the self-attention block of SAGAN. Each is checked against direct computations and finite
//! differences (and spectral normalization against an SVD).

pub mod attention;
pub mod lstm;
pub use train::math;
pub mod mdn;
pub mod spectral;
