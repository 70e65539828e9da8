//! The architecture description: what the safetensors metadata records and what a resumed
//! checkpoint must match, with the name and shape of every tensor it implies.

use serde::{Deserialize, Serialize};

/// The sizes of the generator and discriminator (the paper's figures 1 and 2 at
/// [`Architecture::paper`]).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Architecture {
    /// Edge of the voxel grid: a power of two ≥ 8.
    pub resolution: usize,
    /// Size of the noise vector z.
    pub z_dim: usize,
    /// Generator channels after the linear layer and after each hidden transposed convolution,
    /// `log2(resolution/4)` entries (paper: 256, 128, 64).
    pub g_widths: Vec<usize>,
    /// Discriminator channels after each convolution, `log2(resolution/4)` entries
    /// (paper: 64, 128, 256).
    pub d_widths: Vec<usize>,
    /// Minibatch-discrimination kernels B (paper's reference: 100).
    pub mbd_kernels: usize,
    /// Minibatch-discrimination dimension per kernel C (reference: 5).
    pub mbd_kernel_dim: usize,
    /// Batch norm after the discriminator's first convolution (otherwise a bias).
    pub d_first_batch_norm: bool,
}

impl Default for Architecture {
    fn default() -> Self {
        Self::paper()
    }
}

/// Kernel edge of every (transposed) convolution.
pub const KERNEL: usize = 4;

impl Architecture {
    /// The paper's model at 32³.
    pub fn paper() -> Self {
        Self {
            resolution: 32,
            z_dim: 200,
            g_widths: vec![256, 128, 64],
            d_widths: vec![64, 128, 256],
            mbd_kernels: 100,
            mbd_kernel_dim: 5,
            d_first_batch_norm: true,
        }
    }

    /// The number of up- (down-) sampling layers, `log2(resolution/4)`, or `None` when the
    /// resolution is not a power of two ≥ 8.
    pub fn layers_for(resolution: usize) -> Option<usize> {
        (resolution >= 8 && resolution.is_power_of_two())
            .then(|| (resolution / 4).trailing_zeros() as usize)
    }

    /// Why the architecture is not buildable, if it is not.
    pub fn check(&self) -> Result<(), String> {
        let layers = Self::layers_for(self.resolution).ok_or_else(|| {
            format!("resolution {} is not a power of two of at least 8", self.resolution)
        })?;
        for (name, w) in [("g_widths", &self.g_widths), ("d_widths", &self.d_widths)] {
            if w.len() != layers {
                return Err(format!(
                    "{name} has {} entries but resolution {} needs log2({}/4) = {layers}",
                    w.len(),
                    self.resolution,
                    self.resolution
                ));
            }
            if w.contains(&0) {
                return Err(format!("{name} contains a zero width"));
            }
        }
        if self.z_dim == 0 || self.mbd_kernels == 0 || self.mbd_kernel_dim == 0 {
            return Err("z_dim, mbd_kernels and mbd_kernel_dim must be positive".into());
        }
        Ok(())
    }

    pub fn layers(&self) -> usize {
        self.g_widths.len()
    }

    /// Width of the flattened discriminator features (A of minibatch discrimination).
    pub fn d_features(&self) -> usize {
        self.d_widths.last().copied().unwrap_or(0) * 64
    }

    /// Every learned tensor and running statistic: (name, shape), generator first. These are
    /// the checkpoint's model tensors (see the crate documentation).
    pub fn tensor_shapes(&self) -> Vec<(String, Vec<usize>)> {
        let k = KERNEL;
        let mut out = Vec::new();
        let bn = |out: &mut Vec<(String, Vec<usize>)>, prefix: &str, c: usize| {
            for s in ["weight", "bias", "running_mean", "running_var"] {
                out.push((format!("{prefix}.{s}"), vec![c]));
            }
        };
        let g = &self.g_widths;
        let l = self.layers();
        out.push(("generator.fc.weight".into(), vec![64 * g[0], self.z_dim]));
        out.push(("generator.fc.bias".into(), vec![64 * g[0]]));
        bn(&mut out, "generator.bn0", g[0]);
        for i in 1..l {
            out.push((format!("generator.deconv{i}.weight"), vec![g[i - 1], g[i], k, k, k]));
            bn(&mut out, &format!("generator.bn{i}"), g[i]);
        }
        out.push((format!("generator.deconv{l}.weight"), vec![g[l - 1], 1, k, k, k]));
        out.push((format!("generator.deconv{l}.bias"), vec![1]));
        let d = &self.d_widths;
        for i in 1..=l {
            let cin = if i == 1 { 1 } else { d[i - 2] };
            out.push((format!("discriminator.conv{i}.weight"), vec![d[i - 1], cin, k, k, k]));
            if i > 1 || self.d_first_batch_norm {
                bn(&mut out, &format!("discriminator.bn{i}"), d[i - 1]);
            } else {
                out.push((format!("discriminator.conv{i}.bias"), vec![d[i - 1]]));
            }
        }
        let (a, b, c) = (self.d_features(), self.mbd_kernels, self.mbd_kernel_dim);
        out.push(("discriminator.mbd.theta".into(), vec![a, b, c]));
        out.push(("discriminator.mbd.log_scale".into(), vec![b, c]));
        out.push(("discriminator.mbd.bias".into(), vec![b]));
        out.push(("discriminator.fc.weight".into(), vec![1, a + b]));
        out.push(("discriminator.fc.bias".into(), vec![1]));
        out
    }

    /// Learned parameters of the generator and of the discriminator (running statistics
    /// excluded).
    pub fn parameter_counts(&self) -> (usize, usize) {
        let mut g = 0;
        let mut d = 0;
        for (name, shape) in self.tensor_shapes() {
            if name.ends_with("running_mean") || name.ends_with("running_var") {
                continue;
            }
            let n: usize = shape.iter().product();
            if name.starts_with("generator.") {
                g += n;
            } else {
                d += n;
            }
        }
        (g, d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_parameter_counts() {
        let (g, d) = Architecture::paper().parameter_counts();
        // The spec: G ≈ 5.9 M, D ≈ 10.8 M (minibatch discrimination 8.2 M of it).
        assert!((5.8e6..6.0e6).contains(&(g as f64)), "{g}");
        assert!((10.7e6..10.9e6).contains(&(d as f64)), "{d}");
    }

    #[test]
    fn layer_counts() {
        assert_eq!(Architecture::layers_for(32), Some(3));
        assert_eq!(Architecture::layers_for(16), Some(2));
        assert_eq!(Architecture::layers_for(24), None);
        assert_eq!(Architecture::layers_for(4), None);
        let mut a = Architecture::paper();
        a.resolution = 16;
        assert!(a.check().unwrap_err().contains("needs log2(16/4) = 2"));
    }
}
