//! The VAE-GAN's training data: frames of the demonstrations with their teacher-masked frames
//! and classes, and seeded batches of them.

use candle_core::{Device, Result, Tensor};

use super::{Batch, VaeGan};

/// Frames as 8-bit RGB, row-major HWC (push_sim's convention), one after the other.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameSet {
    pub resolution: usize,
    pub images: Vec<u8>,
    /// The task-focused frames (or the frames themselves for `attention: none`).
    pub masked: Vec<u8>,
    pub objects: Vec<u32>,
    pub colours: Vec<u32>,
}

impl FrameSet {
    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// 8-bit HWC images (one after the other) as (N, 3, S, S) in [−1, 1].
    pub fn to_tensor(pixels: &[u8], n: usize, s: usize, device: &Device) -> Result<Tensor> {
        let mut out = vec![0f32; n * 3 * s * s];
        for (k, image) in pixels.chunks_exact(3 * s * s).enumerate().take(n) {
            for (p, rgb) in image.chunks_exact(3).enumerate() {
                for (c, &v) in rgb.iter().enumerate() {
                    out[((k * 3 + c) * s * s) + p] = v as f32 / 127.5 - 1.0;
                }
            }
        }
        Tensor::from_vec(out, (n, 3, s, s), device)
    }

    /// The inverse of [`FrameSet::to_tensor`]: images (N, 3, S, S) in [−1, 1] as 8-bit HWC,
    /// one after the other, each value `(v + 1)·127.5` rounded and clamped to 0…255.
    pub fn to_pixels(images: &Tensor) -> Result<Vec<u8>> {
        let (n, c, s, s2) = images.dims4()?;
        if c != 3 || s != s2 {
            candle_core::bail!("images of shape {:?}, expected (N, 3, S, S)", images.dims());
        }
        let v = images.flatten_all()?.to_dtype(candle_core::DType::F32)?.to_vec1::<f32>()?;
        let mut out = vec![0u8; n * s * s * 3];
        for k in 0..n {
            for ch in 0..3 {
                for p in 0..s * s {
                    let x = v[(k * 3 + ch) * s * s + p];
                    out[(k * s * s + p) * 3 + ch] =
                        ((x + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8;
                }
            }
        }
        Ok(out)
    }

    /// The frames at `rows` as a batch for `objects` objects and `colours` colours.
    pub fn batch(
        &self,
        rows: &[usize],
        objects: usize,
        colours: usize,
        device: &Device,
    ) -> Result<Batch> {
        let (n, s) = (rows.len(), self.resolution);
        let size = 3 * s * s;
        let gather = |all: &[u8]| -> Vec<u8> {
            rows.iter().flat_map(|&r| all[r * size..(r + 1) * size].iter().copied()).collect()
        };
        let mut one_hots = vec![0f32; n * (objects + colours)];
        for (i, &r) in rows.iter().enumerate() {
            one_hots[i * (objects + colours) + self.objects[r] as usize] = 1.0;
            one_hots[i * (objects + colours) + objects + self.colours[r] as usize] = 1.0;
        }
        let pick = |v: &[u32]| rows.iter().map(|&r| v[r]).collect::<Vec<u32>>();
        Ok(Batch {
            frames: Self::to_tensor(&gather(&self.images), n, s, device)?,
            masked: Self::to_tensor(&gather(&self.masked), n, s, device)?,
            one_hots: Tensor::from_vec(one_hots, (n, objects + colours), device)?,
            objects: Tensor::new(pick(&self.objects), device)?,
            colours: Tensor::new(pick(&self.colours), device)?,
        })
    }
}

impl VaeGan {
    /// One training step on a batch of `batch_size` frames drawn from the stream
    /// `("vaegan/batch", step)`.
    pub fn train_on(&mut self, data: &FrameSet, batch_size: usize) -> Result<super::Losses> {
        if data.is_empty() {
            candle_core::bail!("no frames to train on");
        }
        if data.resolution != self.config.resolution {
            candle_core::bail!(
                "frames of {0}×{0} for a model of {1}×{1}",
                data.resolution,
                self.config.resolution
            );
        }
        let mut rng = train::rng::stream(self.seed, "vaegan/batch", self.step);
        let rows = train::rng::batch_indices(&mut rng, data.len(), batch_size);
        let device = self.encoder_device();
        let b = data.batch(&rows, self.config.objects, self.config.colours, &device)?;
        self.train_step(&b)
    }

    fn encoder_device(&self) -> Device {
        self.opt_eg.vars[0].1.device().clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixels_go_channels_first_into_minus_one_to_one() {
        // One 2×2 image: pixel p has RGB (10p, 10p + 1, 255).
        let px: Vec<u8> = (0..4u8).flat_map(|p| [10 * p, 10 * p + 1, 255]).collect();
        let t = FrameSet::to_tensor(&px, 1, 2, &Device::Cpu).unwrap();
        let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let f = |x: u8| x as f32 / 127.5 - 1.0;
        assert_eq!(v[..4], [f(0), f(10), f(20), f(30)]);
        assert_eq!(v[4..8], [f(1), f(11), f(21), f(31)]);
        assert!(v[8..].iter().all(|&x| x == 1.0));
        let set = FrameSet {
            resolution: 2,
            images: [px.clone(), vec![0; 12]].concat(),
            masked: vec![0; 24],
            objects: vec![1, 5],
            colours: vec![4, 0],
        };
        let b = set.batch(&[1, 0], 6, 5, &Device::Cpu).unwrap();
        assert_eq!(b.objects.to_vec1::<u32>().unwrap(), [5, 1]);
        let oh = b.one_hots.to_vec2::<f32>().unwrap();
        assert_eq!(
            oh[0]
                .iter()
                .enumerate()
                .filter(|(_, v)| **v == 1.0)
                .map(|(i, _)| i)
                .collect::<Vec<_>>(),
            [5, 6]
        );
        assert_eq!(
            oh[1]
                .iter()
                .enumerate()
                .filter(|(_, v)| **v == 1.0)
                .map(|(i, _)| i)
                .collect::<Vec<_>>(),
            [1, 10]
        );
        assert_eq!(b.frames.get(1).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap(), v);
    }

    #[test]
    fn pixels_come_back_from_tensors_rounded_and_clamped() {
        let px: Vec<u8> = (0..2 * 3 * 3 * 3).map(|i| (i * 37 % 256) as u8).collect();
        let t = FrameSet::to_tensor(&px, 2, 3, &Device::Cpu).unwrap();
        assert_eq!(FrameSet::to_pixels(&t).unwrap(), px);
        // One 1×1 image: R beyond 1 clamps to 255, G below −1 to 0, B 0 rounds to 128.
        let t = Tensor::new(&[1.5f32, -2.0, 0.0], &Device::Cpu).unwrap();
        let t = t.reshape((1, 3, 1, 1)).unwrap();
        assert_eq!(FrameSet::to_pixels(&t).unwrap(), [255, 0, 128]);
        let flat = Tensor::zeros((1, 6, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(FrameSet::to_pixels(&flat).is_err());
    }
}
