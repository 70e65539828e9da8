//! The DNA generator (Vondrick and Torralba's adversarial transformer with dilated
//! convolutions, action-conditioned; layers and shapes in [`super`]).

use candle_core::{Device, Result, Tensor};
use conv3d::{Conv3dConfig, ConvTranspose3dConfig};
use train::batchnorm::{bn_forward, Activation, BatchNormInit};
use train::Init;

use super::{tile3d, Conv, Deconv, GeneratorInputs, Net, CONTEXT, PREDICTED, SA};
use crate::model::transform::dna_softmax_steps;
use crate::model::{Architecture, Mode};

pub(super) struct DnaGenerator {
    pub(super) net: Net,
    /// `conv1`…`conv5`, batch norms 0…4.
    encoder: Vec<Conv>,
    /// `deconv1` (batch norm 5), then `deconv2` (bias, linear).
    decoder: Vec<Deconv>,
    k: usize,
}

impl DnaGenerator {
    pub(super) fn new(arch: &Architecture, seed: u64, device: &Device) -> Result<Self> {
        let mut init = Init::new(seed, device);
        let c = |x| arch.channels(x);
        let mut bns = Vec::new();
        let mut encoder = Vec::new();
        // (in, out, dilation) of the full-resolution spatial convolutions.
        let spatial = [(3, c(32), 1), (c(32), c(32), 2), (c(32), c(64), 4), (c(64), c(64), 6)];
        for (i, (cin, cout, d)) in spatial.into_iter().enumerate() {
            let config = Conv3dConfig { stride: [1; 3], padding: [0, d, d], dilation: [1, d, d] };
            let name = format!("generator.conv{}", i + 1);
            encoder.push(Conv::new(&mut init, &name, [cin, cout], [1, 3, 3], config, false)?);
            bns.push(init.batch_norm(&format!("generator.bn{}", i + 1), cout)?);
        }
        let c5 = c(64);
        encoder.push(Conv::new(
            &mut init,
            "generator.conv5",
            [c(64), c5],
            [CONTEXT, 1, 1],
            Conv3dConfig::default(),
            false,
        )?);
        bns.push(init.batch_norm("generator.bn5", c5)?);
        let twice = ConvTranspose3dConfig { stride: [2, 1, 1], ..Default::default() };
        let taps = arch.dna_k * arch.dna_k;
        let deconv1 = Deconv::new(
            &mut init,
            "generator.deconv1",
            [c5 + PREDICTED * SA, c(64)],
            [2, 1, 1],
            twice,
            false,
        )?;
        bns.push(init.batch_norm("generator.bn_deconv1", c(64))?);
        let deconv2 =
            Deconv::new(&mut init, "generator.deconv2", [c(64), taps], [2, 1, 1], twice, true)?;
        Ok(Self {
            net: Net { vars: init.vars, bns },
            encoder,
            decoder: vec![deconv1, deconv2],
            k: arch.dna_k,
        })
    }

    /// The predicted frames (N, 4, 3, H, W).
    pub(super) fn forward(&mut self, inputs: &GeneratorInputs, mode: Mode) -> Result<Tensor> {
        let bns = &mut self.net.bns;
        let mut h = inputs.context.clone();
        for (i, conv) in self.encoder.iter().enumerate() {
            h = conv.forward(&h, false)?;
            h = bn_forward(&mut bns[i].1, &h, Activation::Relu, mode, false)?;
        }
        let (_, _, _, hh, ww) = h.dims5()?;
        let h = Tensor::cat(&[h, tile3d(&inputs.state_actions, 1, hh, ww)?], 1)?;
        let h = self.decoder[0].forward(&h)?;
        let h = bn_forward(&mut bns[self.encoder.len()].1, &h, Activation::Relu, mode, false)?;
        // deconv2's bias, the softmax over the taps and the four steps' DNA: one fused op.
        let logits = self.decoder[1].conv(&h)?;
        let bias = self.decoder[1].bias.as_ref().expect("deconv2 has a bias");
        dna_softmax_steps(&inputs.last, &logits, bias.as_tensor(), self.k)
    }
}
