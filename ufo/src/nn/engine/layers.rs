//! The layers the networks are built of, on the engine's ops: the parameters live in burn's
//! own modules (`Conv2d`, `BatchNorm`), so checkpoints keep their names and shapes.

use std::cell::Cell;
use std::sync::{Arc, Mutex};

use burn::backend::Dispatch;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::ops::{ConvSpec, EngineOps, NormSpec};

/// Conv, BatchNorm (batch statistics in training, running ones at inference), ReLU.
///
/// # Shapes
/// [`ConvBnRelu::forward`] (burn's ops, the reference): `[B, Ci, H, W] -> [B, Co, Ho, Wo]`;
/// [`ConvBnRelu::forward_padded`] (the engine): the same with a border of 1 on both sides,
/// `[B, Ci, H + 2, W + 2] -> [B, Co, Ho + 2, Wo + 2]`.
#[derive(Module, Debug)]
pub struct ConvBnRelu {
    pub conv: Conv2d,
    pub bn: BatchNorm,
}

impl ConvBnRelu {
    /// A square `kernel` (1 or 3) with "same" padding `dilation * (kernel / 2)`.
    pub fn new(c_in: usize, c_out: usize, kernel: usize, stride: usize, dilation: usize, device: &Device) -> Self {
        let p = dilation * (kernel / 2);
        let conv = Conv2dConfig::new([c_in, c_out], [kernel, kernel])
            .with_stride([stride, stride])
            .with_dilation([dilation, dilation])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .init(device);
        ConvBnRelu {
            conv,
            bn: BatchNormConfig::new(c_out).init(device),
        }
    }

    /// The reference forward, burn's own conv2d and batch norm on unpadded NCHW.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        relu(self.bn.forward(self.conv.forward(x)))
    }

    fn spec(&self) -> ConvSpec {
        ConvSpec {
            kernel: self.conv.kernel_size[0],
            stride: self.conv.stride[0],
            dilation: self.conv.dilation[0],
        }
    }

    /// The engine's forward on padded NCHW (one fused op; batch statistics and the running
    /// update in training, BatchNorm folded into the convolution at inference).
    pub fn forward_padded(&self, x: Tensor<4>) -> Tensor<4> {
        let device = x.device();
        let c_out = self.conv.weight.dims()[0];
        let bias = self
            .conv
            .bias
            .as_ref()
            .map_or_else(|| Tensor::zeros([c_out], &device), |b| b.val());
        let spec = norm_spec(&self.bn, x.device().is_autodiff(), true);
        let out = <Dispatch as EngineOps>::conv_norm(
            x.into_dispatch(),
            self.conv.weight.val().into_dispatch(),
            bias.into_dispatch(),
            self.bn.gamma.val().into_dispatch(),
            self.bn.beta.val().into_dispatch(),
            self.spec(),
            spec.clone(),
        );
        update_running(&self.bn, &spec, &device);
        Tensor::from_dispatch(out)
    }
}

/// The specification handed to a normalising op: running statistics at inference.
fn norm_spec(bn: &BatchNorm, training: bool, relu: bool) -> Arc<NormSpec> {
    let read = |t: Tensor<1>| {
        t.into_data()
            .convert::<f32>()
            .try_to_vec::<f32>()
            .expect("f32 statistics")
    };
    let running = (!training).then(|| (read(bn.running_mean.value()), read(bn.running_var.value())));
    Arc::new(NormSpec {
        epsilon: bn.epsilon,
        relu,
        running,
        batch: Mutex::new(None),
    })
}

thread_local! {
    static MOMENTUM: Cell<Option<f64>> = const { Cell::new(None) };
}

/// Runs `f` with every BatchNorm's momentum at least `momentum` for the running-statistics
/// update of the training forwards `f` makes on this thread.
///
/// The training loop passes `1 / (t + 1)` at step `t`: a cumulative average over the first
/// `1 / momentum` steps, then burn's exponential one. With the plain exponential average
/// from the initial (0, 1) the running statistics trail by `ln(ratio) / ln(1 / 0.9)` steps
/// where the true variance is `ratio` away from 1: tens of steps in this network, during which
/// inference (and so the validation loss) is far worse than training.
pub fn with_momentum_at_least<T>(momentum: f64, f: impl FnOnce() -> T) -> T {
    let before = MOMENTUM.with(|m| m.replace(Some(momentum.clamp(0.0, 1.0))));
    let out = f();
    MOMENTUM.with(|m| m.set(before));
    out
}

/// The running statistics' update after a training forward, as burn's `BatchNorm` (with the
/// momentum raised inside [`with_momentum_at_least`]).
fn update_running(bn: &BatchNorm, spec: &NormSpec, device: &Device) {
    let Some((mean, var)) = spec.batch.lock().expect("batch statistics").take() else {
        return;
    };
    let c = mean.len();
    let m = MOMENTUM
        .with(Cell::get)
        .map_or(bn.momentum, |floor| bn.momentum.max(floor));
    let batch = |v: Vec<f32>| Tensor::<1>::from_data(TensorData::new(v, [c]), device).detach();
    let running_mean = bn.running_mean.value_sync().to_device(device);
    let running_var = bn.running_var.value_sync().to_device(device);
    bn.running_mean
        .update(running_mean.mul_scalar(1.0 - m).add(batch(mean).mul_scalar(m)).detach());
    bn.running_var
        .update(running_var.mul_scalar(1.0 - m).add(batch(var).mul_scalar(m)).detach());
}

/// BatchNorm and ReLU on padded planes `[B, C, H + 2, W + 2]`.
pub fn bn_relu_padded(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    let device = x.device();
    let spec = norm_spec(bn, device.is_autodiff(), true);
    let out = <Dispatch as EngineOps>::norm_relu(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        spec.clone(),
        false,
    );
    update_running(bn, &spec, &device);
    Tensor::from_dispatch(out)
}

/// BatchNorm over the rows of sparse features `[n, c]`, then ReLU.
pub fn bn_relu_rows(bn: &BatchNorm, x: Tensor<2>) -> Tensor<2> {
    let device = x.device();
    let spec = norm_spec(bn, device.is_autodiff(), true);
    let out = <Dispatch as EngineOps>::norm_relu(
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
        spec.clone(),
        true,
    );
    update_running(bn, &spec, &device);
    Tensor::from_dispatch(out)
}

/// A head convolution with bias on padded input, unpadded output `[B, Co, Ho, Wo]`.
pub fn conv_head(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let device = x.device();
    let c_out = conv.weight.dims()[0];
    let bias = conv
        .bias
        .as_ref()
        .map_or_else(|| Tensor::zeros([c_out], &device), |b| b.val());
    let spec = ConvSpec {
        kernel: conv.kernel_size[0],
        stride: conv.stride[0],
        dilation: conv.dilation[0],
    };
    Tensor::from_dispatch(<Dispatch as EngineOps>::conv_head(
        x.into_dispatch(),
        conv.weight.val().into_dispatch(),
        bias.into_dispatch(),
        spec,
    ))
}

/// Bilinear resize of padded planes to an interior of `size` (burn's default, corners aligned).
pub fn resize_padded(x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as EngineOps>::resize_bilinear(x.into_dispatch(), size, true))
}

/// Rows `[P, C]` into padded planes `[B, C, H + 2, W + 2]`, row `p` at cell
/// `cells[p] = b * H * W + x * W + y`.
pub fn scatter_rows(rows: Tensor<2>, cells: Arc<Vec<u32>>, batch: usize, h: usize, w: usize) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as EngineOps>::scatter_rows(
        rows.into_dispatch(),
        cells,
        [batch, h, w],
    ))
}

/// An unpadded NCHW tensor with a zero border of 1 (the engine's layout).
pub fn pad_tensor(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    let device = x.device();
    Tensor::zeros([b, c, h + 2, w + 2], &device).slice_assign([0..b, 0..c, 1..h + 1, 1..w + 1], x)
}

/// The interior of a padded tensor.
pub fn unpad_tensor(x: Tensor<4>) -> Tensor<4> {
    let [b, c, h, w] = x.dims();
    x.slice([0..b, 0..c, 1..h - 1, 1..w - 1])
}
