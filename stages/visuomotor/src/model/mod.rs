//! The visuomotor models: the motor network ([`motor`]) and the VAE-GAN ([`vaegan`]).

pub mod bilstm;
pub mod motor;
pub mod motor_train;
pub mod net;
pub mod penalty;
pub mod vaegan;
