//! The training engine's dense ops against burn's own: forward values and the gradients of
//! every input (activations, weights, bias, BatchNorm's gamma and beta) within 1e-4, in
//! training (batch statistics) and at inference (running statistics, folded into the
//! convolution); bilinear resizing, the head convolution, BatchNorm on rows, the BEV scatter.

use std::sync::Arc;

use burn::module::{Param, RunningState};
use burn::nn::conv::Conv2dConfig;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::IndexingUpdateOp;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use tests::{assert_close, vec_of};
use ufo::nn::engine::layers::{
    ConvBnRelu, bn_relu_padded, bn_relu_rows, conv_head, pad_tensor, resize_padded, scatter_rows, unpad_tensor,
    with_momentum_at_least,
};

/// Two identical layers with non-trivial gamma, beta and bias.
fn layers(c_in: usize, c_out: usize, k: usize, s: usize, d: usize, device: &Device) -> (ConvBnRelu, ConvBnRelu) {
    let mut l = ConvBnRelu::new(c_in, c_out, k, s, d, device);
    l.bn.gamma = Param::from_tensor(Tensor::random([c_out], Distribution::Uniform(0.5, 1.5), device));
    l.bn.beta = Param::from_tensor(Tensor::random([c_out], Distribution::Uniform(-0.3, 0.3), device));
    let bias = Tensor::random([c_out], Distribution::Uniform(-0.5, 0.5), device);
    l.conv.bias = Some(Param::from_tensor(bias));
    // Parameters initialise lazily: touch them so that the copy has the same values.
    let _ = l.conv.weight.val();
    // A copy with its own running statistics (a clone would share them).
    let mut copy = l.clone();
    copy.bn.running_mean = RunningState::new(l.bn.running_mean.value_sync());
    copy.bn.running_var = RunningState::new(l.bn.running_var.value_sync());
    (l, copy)
}

#[test]
fn conv_bn_relu_equals_burn_in_training_and_at_inference() {
    let device = Device::flex().autodiff();
    // (c_in, c_out, kernel, stride, dilation, height, width): the U-Net's and the segmentation
    // network's shapes at small sizes, widths around the 16-lane vectors and 64-pixel tiles.
    for &(c_in, c_out, k, s, d, h, w) in &[
        (8, 6, 3, 1, 1, 9, 21),
        (5, 13, 3, 1, 1, 6, 70),
        (6, 8, 3, 2, 1, 10, 33),
        (7, 5, 3, 2, 1, 9, 18),
        (4, 7, 3, 1, 2, 8, 19),
        (9, 6, 1, 1, 1, 5, 17),
    ] {
        let what = format!("conv {c_in}->{c_out} k{k} s{s} d{d} at {h}x{w}");
        let (reference, engine) = layers(c_in, c_out, k, s, d, &device);
        device.seed(5);
        let x0 = Tensor::<4>::random([2, c_in, h, w], Distribution::Normal(0.0, 1.0), &device);
        let (ho, wo) = (
            (h + 2 * d * (k / 2) - d * (k - 1) - 1) / s + 1,
            (w + 2 * d * (k / 2) - d * (k - 1) - 1) / s + 1,
        );
        let r = Tensor::<4>::random([2, c_out, ho, wo], Distribution::Normal(0.0, 1.0), &device);

        let xa = x0.clone().require_grad();
        let ya = reference.forward(xa.clone());
        let ga = (ya.clone() * r.clone()).sum().backward();
        let xb = x0.clone().require_grad();
        let yb = unpad_tensor(engine.forward_padded(pad_tensor(xb.clone())));
        let gb = (yb.clone() * r.clone()).sum().backward();

        assert_close(&format!("{what}: forward"), vec_of(yb), vec_of(ya), 1e-4);
        let (dxb, dxa) = (
            vec_of(xb.grad(&gb).expect("gradient")),
            vec_of(xa.grad(&ga).expect("gradient")),
        );
        assert_close(&format!("{what}: d input"), dxb, dxa, 1e-4);
        let pair = |a: Option<Tensor<4>>, b: Option<Tensor<4>>| (vec_of(b.expect("engine")), vec_of(a.expect("burn")));
        let (e, b) = pair(reference.conv.weight.grad(&ga), engine.conv.weight.grad(&gb));
        assert_close(&format!("{what}: d weight"), e, b, 1e-4);
        macro_rules! g1 {
            ($p:expr, $g:expr) => {
                vec_of($p.grad($g).expect("gradient"))
            };
        }
        let (rb, eb) = (
            reference.conv.bias.as_ref().expect("bias"),
            engine.conv.bias.as_ref().expect("bias"),
        );
        assert_close(&format!("{what}: d bias"), g1!(eb, &gb), g1!(rb, &ga), 1e-4);
        assert_close(
            &format!("{what}: d gamma"),
            g1!(engine.bn.gamma, &gb),
            g1!(reference.bn.gamma, &ga),
            1e-4,
        );
        assert_close(
            &format!("{what}: d beta"),
            g1!(engine.bn.beta, &gb),
            g1!(reference.bn.beta, &ga),
            1e-4,
        );
        // The running statistics moved alike.
        let running = |bn: &BatchNorm| {
            (
                vec_of(bn.running_mean.value_sync()),
                vec_of(bn.running_var.value_sync()),
            )
        };
        let ((em, ev), (rm, rv)) = (running(&engine.bn), running(&reference.bn));
        assert_close(&format!("{what}: running mean"), em, rm, 1e-5);
        assert_close(&format!("{what}: running var"), ev, rv, 1e-5);

        // Inference: running statistics, BatchNorm folded into the convolution.
        let (re, ee) = (reference.valid(), engine.valid());
        let xi = x0.clone().inner();
        let yi_ref = re.forward(xi.clone());
        let yi = unpad_tensor(ee.forward_padded(pad_tensor(xi)));
        assert_close(&format!("{what}: inference"), vec_of(yi), vec_of(yi_ref), 1e-4);
    }
}

#[test]
fn resize_head_norm_and_scatter_equal_burn() {
    let device = Device::flex().autodiff();
    device.seed(3);
    // Bilinear resize, corners aligned (burn's default), up by 2 and to an odd size.
    for (h, w, ho, wo) in [(4, 9, 8, 18), (5, 7, 11, 13), (16, 16, 32, 32)] {
        let x0 = Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &device);
        let r = Tensor::<4>::random([2, 3, ho, wo], Distribution::Normal(0.0, 1.0), &device);
        let xa = x0.clone().require_grad();
        let ya = interpolate(
            xa.clone(),
            InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([ho, wo]),
        );
        let ga = (ya.clone() * r.clone()).sum().backward();
        let xb = x0.require_grad();
        let yb = unpad_tensor(resize_padded(pad_tensor(xb.clone()), [ho, wo]));
        let gb = (yb.clone() * r).sum().backward();
        assert_close("resize forward", vec_of(yb), vec_of(ya), 1e-5);
        assert_close(
            "resize d input",
            vec_of(xb.grad(&gb).expect("g")),
            vec_of(xa.grad(&ga).expect("g")),
            1e-5,
        );
    }
    // The 1x1 head with bias.
    let conv = Conv2dConfig::new([6, 10], [1, 1]).init(&device);
    let x0 = Tensor::<4>::random([2, 6, 7, 20], Distribution::Normal(0.0, 1.0), &device);
    let r = Tensor::<4>::random([2, 10, 7, 20], Distribution::Normal(0.0, 1.0), &device);
    let xa = x0.clone().require_grad();
    let ga = (conv.forward(xa.clone()) * r.clone()).sum().backward();
    let wa = vec_of(conv.weight.grad(&ga).expect("g"));
    let xb = x0.require_grad();
    let yb = conv_head(&conv, pad_tensor(xb.clone()));
    assert_close(
        "head forward",
        vec_of(yb.clone()),
        vec_of(conv.forward(xa.clone())),
        1e-5,
    );
    let gb = (yb * r).sum().backward();
    assert_close(
        "head d input",
        vec_of(xb.grad(&gb).expect("g")),
        vec_of(xa.grad(&ga).expect("g")),
        1e-5,
    );
    assert_close("head d weight", vec_of(conv.weight.grad(&gb).expect("g")), wa, 1e-5);
    // BatchNorm + ReLU on rows [n, c] (the sparse features) and on padded planes.
    let bn_a = BatchNormConfig::new(5).init(&device);
    let bn_b = BatchNormConfig::new(5).init(&device);
    let x0 = Tensor::<2>::random([301, 5], Distribution::Normal(0.5, 2.0), &device);
    let r = Tensor::<2>::random([301, 5], Distribution::Normal(0.0, 1.0), &device);
    let xa = x0.clone().require_grad();
    let ya = burn::tensor::activation::relu(
        bn_a.forward(xa.clone().swap_dims(0, 1).reshape([1, 5, 301]))
            .reshape([5, 301])
            .swap_dims(0, 1),
    );
    let ga = (ya.clone() * r.clone()).sum().backward();
    let xb = x0.require_grad();
    let yb = bn_relu_rows(&bn_b, xb.clone());
    let gb = (yb.clone() * r).sum().backward();
    assert_close("rows forward", vec_of(yb), vec_of(ya), 1e-5);
    assert_close(
        "rows d input",
        vec_of(xb.grad(&gb).expect("g")),
        vec_of(xa.grad(&ga).expect("g")),
        1e-4,
    );
    let x0 = Tensor::<4>::random([2, 5, 6, 9], Distribution::Normal(0.0, 1.0), &device);
    let bn_c = BatchNormConfig::new(5).init(&device);
    let yp = unpad_tensor(bn_relu_padded(&bn_c, pad_tensor(x0.clone())));
    let yr = burn::tensor::activation::relu(BatchNormConfig::new(5).init(&device).forward(x0));
    assert_close("planes forward", vec_of(yp), vec_of(yr), 1e-5);
    // The BEV scatter: rows into their cells, like select_assign into [B * H * W, C].
    let (b, h, w, c) = (2, 5, 6, 3);
    let cells: Vec<u32> = vec![0, 7, 29, 30, 44, 59];
    let rows = Tensor::<2>::random([cells.len(), c], Distribution::Normal(0.0, 1.0), &device);
    let idx = Tensor::<1, Int>::from_data(
        TensorData::new(cells.iter().map(|&v| v as i64).collect::<Vec<_>>(), [cells.len()]),
        &device,
    );
    let dense = Tensor::<2>::zeros([b * h * w, c], &device)
        .select_assign(0, idx, rows.clone(), IndexingUpdateOp::Add)
        .reshape([b, h, w, c])
        .permute([0, 3, 1, 2]);
    let got = unpad_tensor(scatter_rows(rows, Arc::new(cells), b, h, w));
    assert_close("scatter", vec_of(got), vec_of(dense), 0.0);
}

#[test]
fn a_raised_momentum_moves_the_running_statistics_by_hand_computed_amounts() {
    // Rows (1, 10), (3, 30): batch mean (2, 20), variance (1, 100) (biased, as burn's).
    let device = Device::flex().autodiff();
    let rows = || Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 10.0, 3.0, 30.0], [2, 2]), &device);
    let stats = |bn: &BatchNorm| {
        (
            vec_of(bn.running_mean.value_sync()),
            vec_of(bn.running_var.value_sync()),
        )
    };
    // burn's own momentum (0.1) from (0, 1): 0.9 * 0 + 0.1 * 2 = 0.2, 0.9 * 1 + 0.1 * 100 = 10.9.
    let bn: BatchNorm = BatchNormConfig::new(2).init(&device);
    drop(bn_relu_rows(&bn, rows()));
    let (mean, var) = stats(&bn);
    assert_close("mean at 0.1", mean, vec![0.2, 2.0], 1e-5);
    assert_close("variance at 0.1", var, vec![1.0, 10.9], 1e-5);
    // Momentum 1: the batch's statistics replace the running ones; outside the scope, 0.1 again.
    let bn: BatchNorm = BatchNormConfig::new(2).init(&device);
    with_momentum_at_least(1.0, || drop(bn_relu_rows(&bn, rows())));
    let (mean, var) = stats(&bn);
    assert_close("mean at 1", mean, vec![2.0, 20.0], 1e-5);
    assert_close("variance at 1", var, vec![1.0, 100.0], 1e-5);
    drop(bn_relu_rows(&bn, rows()));
    assert_close("mean after the scope", stats(&bn).0, vec![2.0, 20.0], 1e-5);
    // A floor below burn's momentum leaves it at 0.1.
    let bn: BatchNorm = BatchNormConfig::new(2).init(&device);
    with_momentum_at_least(0.01, || drop(bn_relu_rows(&bn, rows())));
    assert_close("mean at a floor of 0.01", stats(&bn).0, vec![0.2, 2.0], 1e-5);
}
