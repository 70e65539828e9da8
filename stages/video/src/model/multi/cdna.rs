//! The CDNA generator (the seed's figure 3; layers and shapes in [`super`]).

use candle_core::{Device, Result, Tensor, Var};
use conv3d::ConvTranspose3dConfig;
use train::batchnorm::{bn_forward, Activation, BatchNormInit};
use train::Init;

use super::{conv_config, dense, tile3d, Conv, Deconv, GeneratorInputs, Net, PREDICTED, SA};
use crate::model::transform::{cdna_by_channel, mask_blend, normalize_kernels};
use crate::model::{Architecture, Mode};

/// Side of the bottleneck (64 / 8).
const BOTTLENECK: usize = 8;

pub(super) struct CdnaGenerator {
    pub(super) net: Net,
    /// `conv1`…`conv5`, batch norms 0…4.
    encoder: Vec<Conv>,
    dense_w: Var,
    dense_b: Var,
    /// `deconv1`…`deconv4`, batch norms 5…8.
    decoder: Vec<Deconv>,
    masks: Conv,
    /// Channels of the bottleneck.
    c5: usize,
    kernels: usize,
    k: usize,
}

impl CdnaGenerator {
    pub(super) fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let mut init = Init::new(seed, device);
        let c = |x| arch.channels(x);
        let mut bns = Vec::new();
        let mut encoder = Vec::new();
        // (in, out, kernel, stride) per encoder layer.
        let layers = [
            (3, c(32), [1, 3, 3], [1, 2, 2]),
            (c(32), c(64), [1, 3, 3], [1, 1, 1]),
            (c(64), c(128), [1, 3, 3], [1, 2, 2]),
            (c(128), c(256), [1, 3, 3], [1, 1, 1]),
            (c(256), c(256), [2, 3, 3], [2, 2, 2]),
        ];
        for (i, (cin, cout, kernel, stride)) in layers.into_iter().enumerate() {
            let name = format!("generator.conv{}", i + 1);
            encoder.push(Conv::new(
                &mut init,
                &name,
                [cin, cout],
                kernel,
                conv_config(stride),
                false,
            )?);
            bns.push(init.batch_norm(&format!("generator.bn{}", i + 1), cout)?);
        }
        let c5 = c(256);
        let (kernels, k) = (arch.cdna_kernels, arch.cdna_k);
        let features = c5 * BOTTLENECK * BOTTLENECK + PREDICTED * SA;
        let outputs = kernels * PREDICTED * k * k;
        let dense_w = init.normal("generator.dense.weight", &[outputs, features], 0.0, 0.02)?;
        let dense_b = init.constant("generator.dense.bias", &[outputs], 0.0)?;
        let up = ConvTranspose3dConfig {
            stride: [1, 2, 2],
            padding: [0, 1, 1],
            output_padding: [0; 3],
            dilation: [1; 3],
        };
        // (in, out, kernel, config) per decoder layer; deconv4's input holds the skip.
        let layers = [
            (c5 + PREDICTED * SA, c(256), [PREDICTED, 1, 1], ConvTranspose3dConfig::default()),
            (c(256), c(128), [1, 4, 4], up),
            (c(128), c(64), [1, 4, 4], up),
            (c(64) + 2 * c(32), c(32), [1, 4, 4], up),
        ];
        let mut decoder = Vec::new();
        for (i, (cin, cout, kernel, config)) in layers.into_iter().enumerate() {
            let name = format!("generator.deconv{}", i + 1);
            decoder.push(Deconv::new(&mut init, &name, [cin, cout], kernel, config, false)?);
            bns.push(init.batch_norm(&format!("generator.bn_deconv{}", i + 1), cout)?);
        }
        let masks = Conv::new(
            &mut init,
            "generator.masks",
            [c(32), kernels + 1],
            [1, 1, 1],
            Default::default(),
            true,
        )?;
        Ok(Self {
            net: Net { vars: init.vars, bns },
            encoder,
            dense_w,
            dense_b,
            decoder,
            masks,
            c5,
            kernels,
            k,
        })
    }

    /// The predicted frames (N, 4, 3, H, W).
    pub(super) fn forward(&mut self, inputs: &GeneratorInputs, mode: Mode) -> Result<Tensor> {
        let n = inputs.context.dim(0)?;
        let bns = &mut self.net.bns;
        let mut h = inputs.context.clone();
        let mut skip = None;
        for (i, conv) in self.encoder.iter().enumerate() {
            h = conv.forward(&h, false)?;
            h = bn_forward(&mut bns[i].1, &h, Activation::Relu, mode, false)?;
            if i == 0 {
                skip = Some(h.clone());
            }
        }
        let bottleneck = h;

        let features =
            Tensor::cat(&[bottleneck.flatten_from(1)?, inputs.state_actions.clone()], 1)?;
        let kernels = dense(&features, &self.dense_w, &self.dense_b, mode)?;
        let kernels =
            normalize_kernels(&kernels.reshape((n, self.kernels, PREDICTED, self.k, self.k))?)?;

        let tiled = tile3d(&inputs.state_actions, 1, BOTTLENECK, BOTTLENECK)?;
        let mut h = Tensor::cat(&[bottleneck, tiled], 1)?;
        debug_assert_eq!(h.dim(1)?, self.c5 + PREDICTED * SA);
        let e = self.encoder.len();
        for (i, deconv) in self.decoder.iter().enumerate() {
            if i == 3 {
                // conv1's output (N, c(32), 2, 32, 32): its two time steps side by side on
                // channels, the same for each of the four predicted steps.
                let skip = skip.as_ref().expect("the encoder has a first layer");
                let (_, c1, t, sh, sw) = skip.dims5()?;
                let skip = skip.reshape((n, c1 * t, 1, sh, sw))?;
                let skip = skip.broadcast_as((n, c1 * t, PREDICTED, sh, sw))?.contiguous()?;
                h = Tensor::cat(&[h, skip], 1)?;
            }
            h = deconv.forward(&h)?;
            h = bn_forward(&mut bns[e + i].1, &h, Activation::Relu, mode, false)?;
        }
        let masks = self.masks.forward(&h, false)?;

        // Every step's K transformations of frame₂ at once, (N, 3, K, 4, H, W), then the masks'
        // softmax and blend (mask 0 the copy of frame₂) in one fused op.
        let last = &inputs.last;
        let (_, c, fh, fw) = last.dims4()?;
        let all = kernels.reshape((n, self.kernels * PREDICTED, self.k, self.k))?;
        let moved =
            cdna_by_channel(last, &all)?.reshape((n, c, self.kernels, PREDICTED, fh, fw))?;
        mask_blend(&masks, last, &moved)
    }
}
