//! Image encoders: this project's small strided CNN and torchvision's ResNet-18.
//! Names match the checkpoint keys under `encoder.` (torchvision's for ResNet-18).
use candle_core::{Module, ModuleT, Result, Tensor};
use candle_nn::{batch_norm, conv2d, conv2d_no_bias, linear, BatchNorm, BatchNormConfig, Conv2d, Conv2dConfig, Linear, VarBuilder};

/// torch's BatchNorm2d defaults; only eps matters in eval mode.
fn bn_config() -> BatchNormConfig {
    BatchNormConfig { eps: 1e-5, remove_mean: true, affine: true, momentum: 0.1 }
}

fn conv_config(padding: usize, stride: usize) -> Conv2dConfig {
    Conv2dConfig { padding, stride, dilation: 1, groups: 1, cudnn_fwd_algo: None }
}

/// Kernel size of the small encoder's first convolution (the rest are 3×3).
pub const SMALL_FIRST_KERNEL: usize = 5;

/// `conv1..convN` (stride 2, ReLU), global average pool, `fc` to the feature.
#[derive(Debug, Clone)]
pub struct SmallEncoder {
    convs: Vec<Conv2d>,
    fc: Linear,
}

impl SmallEncoder {
    pub fn new(channels: &[usize], feature: usize, vb: VarBuilder) -> Result<Self> {
        let mut convs = Vec::with_capacity(channels.len());
        let mut inputs = 3;
        for (i, &outputs) in channels.iter().enumerate() {
            let kernel = if i == 0 { SMALL_FIRST_KERNEL } else { 3 };
            convs.push(conv2d(inputs, outputs, kernel, conv_config(kernel / 2, 2), vb.pp(format!("conv{}", i + 1)))?);
            inputs = outputs;
        }
        Ok(SmallEncoder { convs, fc: linear(inputs, feature, vb.pp("fc"))? })
    }
}

impl Module for SmallEncoder {
    /// `[B, 3, H, W]` → `[B, feature]`.
    fn forward(&self, image: &Tensor) -> Result<Tensor> {
        let mut x = image.clone();
        for conv in &self.convs {
            x = conv.forward(&x)?.relu()?;
        }
        let pooled = x.mean((2, 3))?;
        self.fc.forward(&pooled)
    }
}

/// torchvision's `BasicBlock`: two 3×3 convs with BatchNorm, identity or 1×1 downsample.
#[derive(Debug, Clone)]
struct BasicBlock {
    conv1: Conv2d,
    bn1: BatchNorm,
    conv2: Conv2d,
    bn2: BatchNorm,
    downsample: Option<(Conv2d, BatchNorm)>,
}

impl BasicBlock {
    fn new(inputs: usize, outputs: usize, stride: usize, vb: VarBuilder) -> Result<Self> {
        let downsample = if stride != 1 || inputs != outputs {
            Some((
                conv2d_no_bias(inputs, outputs, 1, conv_config(0, stride), vb.pp("downsample.0"))?,
                batch_norm(outputs, bn_config(), vb.pp("downsample.1"))?,
            ))
        } else {
            None
        };
        Ok(BasicBlock {
            conv1: conv2d_no_bias(inputs, outputs, 3, conv_config(1, stride), vb.pp("conv1"))?,
            bn1: batch_norm(outputs, bn_config(), vb.pp("bn1"))?,
            conv2: conv2d_no_bias(outputs, outputs, 3, conv_config(1, 1), vb.pp("conv2"))?,
            bn2: batch_norm(outputs, bn_config(), vb.pp("bn2"))?,
            downsample,
        })
    }
}

impl Module for BasicBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.bn1.forward_t(&self.conv1.forward(x)?, false)?.relu()?;
        let y = self.bn2.forward_t(&self.conv2.forward(&y)?, false)?;
        let shortcut = match &self.downsample {
            Some((conv, bn)) => bn.forward_t(&conv.forward(x)?, false)?,
            None => x.clone(),
        };
        (y + shortcut)?.relu()
    }
}

/// torchvision `resnet18()` in eval mode, `fc` included: `[B, 3, H, W]` → `[B, 1000]`.
#[derive(Debug, Clone)]
pub struct ResNet18 {
    conv1: Conv2d,
    bn1: BatchNorm,
    layers: Vec<BasicBlock>,
    fc: Linear,
}

/// ResNet-18's stage widths and the stride of each stage's first block.
const RESNET18_STAGES: [(usize, usize); 4] = [(64, 1), (128, 2), (256, 2), (512, 2)];
pub const RESNET18_LOGITS: usize = 1000;

impl ResNet18 {
    pub fn new(vb: VarBuilder) -> Result<Self> {
        let mut layers = Vec::with_capacity(8);
        let mut inputs = 64;
        for (stage, &(outputs, stride)) in RESNET18_STAGES.iter().enumerate() {
            let stage_vb = vb.pp(format!("layer{}", stage + 1));
            layers.push(BasicBlock::new(inputs, outputs, stride, stage_vb.pp("0"))?);
            layers.push(BasicBlock::new(outputs, outputs, 1, stage_vb.pp("1"))?);
            inputs = outputs;
        }
        Ok(ResNet18 {
            conv1: conv2d_no_bias(3, 64, 7, conv_config(3, 2), vb.pp("conv1"))?,
            bn1: batch_norm(64, bn_config(), vb.pp("bn1"))?,
            layers,
            fc: linear(512, RESNET18_LOGITS, vb.pp("fc"))?,
        })
    }
}

impl Module for ResNet18 {
    fn forward(&self, image: &Tensor) -> Result<Tensor> {
        let x = self.bn1.forward_t(&self.conv1.forward(image)?, false)?.relu()?;
        // MaxPool2d(3, stride 2, padding 1): the input is post-ReLU (≥ 0), so zero padding
        // never wins a max and equals torch's -inf padding.
        let x = x.pad_with_zeros(2, 1, 1)?.pad_with_zeros(3, 1, 1)?.max_pool2d_with_stride(3, 2)?;
        let mut x = x;
        for block in &self.layers {
            x = block.forward(&x)?;
        }
        self.fc.forward(&x.mean((2, 3))?)
    }
}
