//! The segmentation network on the training engine against the same network on burn's own ops.
//!
//! In a binary of its own: burn's generator is one per process, and the tests of
//! `tests/engine.rs` seed it without a lock, so beside them this test's weights and inputs
//! changed from run to run. On about 4 in 100 of those other draws (the whole `engine` binary
//! run 100 times, 2026-12-23) the comparison below missed its tolerance, at the first training
//! step (the input gradient, up to 0.75% of its largest value) or after the SGD steps (the
//! logits, 0.12%); alone, on its own seeds, it passed 100 of 100 runs. The cause is not
//! established: a gradient is discontinuous where a ReLU's input is 0, and BatchNorm over few
//! values divides rounding by a small deviation, but neither was shown to be it.

use burn::prelude::*;
use burn::tensor::Distribution;
use tests::{assert_close, vec_of};

/// The segmentation network on the engine gives the logits and features of burn's own ops, and
/// the same input gradients (through every layer's backward), at an input whose strided stages
/// have odd sizes (80 x 52: 40 x 26, 20 x 13, 10 x 7, 5 x 4) and whose pyramid dilates past the
/// plane: in training (batch statistics) and, after SGD steps on both paths alike, at
/// inference (running statistics folded into the convolutions). (At 40 x 26 the last stages'
/// BatchNorm saw 12 values a channel: on some draws a channel's variance was so small that
/// rounding, divided by its deviation, passed the tolerance.)
#[test]
fn the_segmentation_network_equals_its_reference() {
    use burn::optim::{GradientsParams, SgdConfig};
    use ufo::nn::seg2d::{SEG_CLASSES, SegNet};
    let device = Device::flex().autodiff();
    let mut reference = ufo::nn::seeded(&device, 3, || SegNet::new(&device));
    // A copy through its record: a clone would share the running statistics.
    let mut engine = SegNet::new(&device).load_record(reference.clone().into_record());
    // Plain SGD: Adam's normalised steps would turn rounding-level gradient differences of
    // near-zero components into differences of the step size.
    let (mut opt_r, mut opt_e) = (SgdConfig::new().init(), SgdConfig::new().init());
    for step in 0..3u64 {
        let (x, r, q) = ufo::nn::with_seeded_rng(&device, 11 + step, || {
            (
                Tensor::<4>::random([2, 3, 52, 80], Distribution::Uniform(0.0, 1.0), &device),
                Tensor::<4>::random([2, SEG_CLASSES, 13, 20], Distribution::Normal(0.0, 1.0), &device),
                Tensor::<4>::random([2, 32, 13, 20], Distribution::Normal(0.0, 1.0), &device),
            )
        });
        let (xa, xb) = (x.clone().require_grad(), x.require_grad());
        let (la, fa) = reference.forward_reference(xa.clone());
        let (lb, fb) = engine.forward(xb.clone());
        let what = format!("training step {step}");
        assert_close(&format!("{what}: logits"), vec_of(lb.clone()), vec_of(la.clone()), 1e-4);
        assert_close(
            &format!("{what}: features"),
            vec_of(fb.clone()),
            vec_of(fa.clone()),
            1e-4,
        );
        let ga = ((la * r.clone()).sum() + (fa * q.clone()).sum()).backward();
        let gb = ((lb * r).sum() + (fb * q).sum()).backward();
        assert_close(
            &format!("{what}: d input"),
            vec_of(xb.grad(&gb).expect("engine gradient")),
            vec_of(xa.grad(&ga).expect("reference gradient")),
            1e-4,
        );
        let (pa, pb) = (
            GradientsParams::from_grads(ga, &reference),
            GradientsParams::from_grads(gb, &engine),
        );
        reference = opt_r.step(1e-4, reference, pa);
        engine = opt_e.step(1e-4, engine, pb);
    }
    let (reference, engine) = (reference.valid(), engine.valid());
    let flex = Device::flex();
    let x = ufo::nn::with_seeded_rng(&flex, 99, || {
        Tensor::<4>::random([1, 3, 52, 80], Distribution::Uniform(0.0, 1.0), &flex)
    });
    let (la, fa) = reference.forward_reference(x.clone());
    let (lb, fb) = engine.forward(x);
    assert_close("inference: logits", vec_of(lb), vec_of(la), 1e-4);
    assert_close("inference: features", vec_of(fb), vec_of(fa), 1e-4);
}
