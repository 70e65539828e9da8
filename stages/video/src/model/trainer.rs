//! Training and prediction of the video GANs.
