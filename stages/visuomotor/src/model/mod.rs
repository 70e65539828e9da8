//! The visuomotor models: the motor network ([`motor`]); the VAE-GAN follows.

pub mod motor;
