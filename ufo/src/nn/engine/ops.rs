//! The engine's burn custom ops (`#[backend_extension(Flex, Autodiff)]`), each with its own
//! backward: convolution + batch normalisation + ReLU, the head convolution, batch
//! normalisation + ReLU alone (planes or rows), bilinear resizing, and the scatter of pillar
//! rows into a dense BEV map.
//!
//! On `Flex` (inference: `model.valid()`) batch normalisation uses its running statistics and
//! is folded into the convolution's epilogue: one pass writes `relu(conv * scale + shift)`. On
//! `Autodiff<Flex>` (training) it uses the batch's statistics, computed from the convolution's
//! output tiles as they are written, and hands them back to the module through
//! [`NormSpec::batch`] for the running update.
//!
//! Dense activations are padded NCHW ([`Plane`], border 1) between these ops.

use std::sync::{Arc, Mutex};

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::prelude::*;
use burn::tensor::DType;

use super::conv::{
    Epilogue, Moments, Pass, Tap, input_grad_stride2, out_size, taps_stride1, taps_stride1_transposed, taps_stride2,
};
use super::norm::{self, BatchStats, Layout};
use super::plane::{Plane, deinterleave, repad};
use super::{conv::Packed, profile, resize};

/// The border of the engine's dense activations.
pub const PAD: usize = 1;

/// Row-major f32 data of a flex tensor (a copy only when it is a strided view).
pub fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    assert_eq!(t.dtype(), DType::F32, "the engine runs in f32");
    match t.as_slice::<f32>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(t.to_contiguous().as_slice::<f32>().expect("contiguous tensor").to_vec()),
    }
}

pub fn dims(t: &FlexTensor) -> Vec<usize> {
    t.layout().shape().iter().copied().collect()
}

pub fn tensor(data: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

/// A 2D convolution: square kernel 1 or 3, stride 1 or 2 (3x3 only), dilation (stride 1 only),
/// "same" padding `dilation * (kernel / 2)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvSpec {
    pub kernel: usize,
    pub stride: usize,
    pub dilation: usize,
}

impl ConvSpec {
    fn check(&self) {
        assert!(self.kernel == 1 || self.kernel == 3, "kernels 1 and 3");
        assert!(
            self.stride == 1 || (self.stride == 2 && self.kernel == 3 && self.dilation == 1),
            "stride 2: 3x3"
        );
        assert!(self.dilation >= 1);
    }

    /// Output geometry for input `xg`, with border `pad`.
    pub fn output(&self, xg: Plane, c_out: usize, pad: usize) -> Plane {
        let (k, s, d) = (self.kernel, self.stride, self.dilation);
        Plane::new(
            xg.batch,
            c_out,
            out_size(xg.height, k, s, d),
            out_size(xg.width, k, s, d),
            pad,
        )
    }
}

/// Batch normalisation's settings and what it exchanges with its module.
#[derive(Debug, Default)]
pub struct NormSpec {
    pub epsilon: f64,
    pub relu: bool,
    /// Running mean and variance, used on `Flex` (inference).
    pub running: Option<(Vec<f32>, Vec<f32>)>,
    /// The batch mean and variance of the last training forward, for the running update.
    pub batch: Mutex<Option<(Vec<f32>, Vec<f32>)>>,
}

/// The source a convolution reads, prepared for its taps: the input tensor itself, or a copy
/// with a larger border (dilation) or deinterleaved (stride 2).
#[derive(Debug)]
struct Source {
    data: SourceData,
    plane: Plane,
    taps: Vec<Tap>,
    order: Vec<(usize, usize)>,
}

#[derive(Debug)]
enum SourceData {
    /// A contiguous tensor read in place (a clone shares its storage).
    Tensor(FlexTensor),
    Owned(Vec<f32>),
}

impl Source {
    fn data(&self) -> &[f32] {
        match &self.data {
            SourceData::Tensor(t) => t.as_slice::<f32>().expect("contiguous f32 source"),
            SourceData::Owned(v) => v,
        }
    }
}

fn source(x: &FlexTensor, xg: Plane, spec: ConvSpec) -> Source {
    spec.check();
    let vals = values(x);
    if spec.stride == 2 {
        let (taps, order) = taps_stride2(xg);
        return Source {
            data: SourceData::Owned(deinterleave(&vals, xg)),
            plane: xg,
            taps,
            order,
        };
    }
    let p = spec.dilation * (spec.kernel / 2);
    let (data, plane) = if xg.pad >= p {
        let data = match vals {
            std::borrow::Cow::Borrowed(_) => SourceData::Tensor(x.clone()),
            std::borrow::Cow::Owned(v) => SourceData::Owned(v),
        };
        (data, xg)
    } else {
        let (v, g) = repad(&vals, xg, p);
        (SourceData::Owned(v), g)
    };
    let (taps, order) = taps_stride1(spec.kernel, spec.dilation, plane.pad);
    Source {
        data,
        plane,
        taps,
        order,
    }
}

/// `conv(x) * scale + shift` (optional ReLU) into a new activation of geometry `og`.
fn convolve(
    src: &Source,
    w: &[f32],
    c_out: usize,
    stride: usize,
    og: Plane,
    epi: &Epilogue,
    stats: bool,
) -> (Vec<f32>, Option<Vec<Moments>>) {
    let k = if src.order.len() == 9 { 3 } else { 1 };
    let packed = Packed::forward(w, c_out, src.plane.channels, [k, k], &src.order);
    let mut out = vec![0.0f32; og.len()];
    let pass = Pass {
        src: src.data(),
        src_plane: src.plane,
        row_step: stride,
        taps: &src.taps,
        weights: &packed,
    };
    let m = pass.run(&mut out, og, epi, stats);
    (out, m)
}

/// The gradients of a convolution given the gradient `dz` of its output (border >= 1):
/// `(d input in geometry xg, d weights in burn's layout)`.
fn conv_backward(c: &ConvCore, dz: &[f32], zg: Plane, want_x: bool, want_w: bool) -> (Vec<f32>, Vec<f32>) {
    let (src, xg, w, c_out, spec) = (&c.src, c.xg, &c.weight[..], c.c_out, c.conv);
    let (k, c_in) = (spec.kernel, xg.channels);
    let dw = if want_w {
        let packed = Packed::forward(w, c_out, c_in, [k, k], &src.order);
        let pass = Pass {
            src: src.data(),
            src_plane: src.plane,
            row_step: spec.stride,
            taps: &src.taps,
            weights: &packed,
        };
        let g = profile::time(
            || format!("conv bwd weights {xg:?} -> {c_out} s{}", spec.stride),
            || pass.weight_grad(dz, zg),
        );
        // [tap][co][ci] -> [co][ci][ky][kx]
        let mut out = vec![0.0f32; c_out * c_in * k * k];
        for (t, &(ky, kx)) in src.order.iter().enumerate() {
            for co in 0..c_out {
                for ci in 0..c_in {
                    out[((co * c_in + ci) * k + ky) * k + kx] = g[(t * c_out + co) * c_in + ci];
                }
            }
        }
        out
    } else {
        Vec::new()
    };
    let dx = if want_x {
        let _t = profile::Timer::new(|| format!("conv bwd input {xg:?} <- {c_out} s{}", spec.stride));
        let mut dx = vec![0.0f32; xg.len()];
        if spec.stride == 2 {
            input_grad_stride2(dz, zg, w, c_in, &mut dx, xg);
        } else {
            let p = spec.dilation * (k / 2);
            let (dzp, dzg) = if zg.pad >= p {
                (std::borrow::Cow::Borrowed(dz), zg)
            } else {
                let (v, g) = repad(dz, zg, p);
                (std::borrow::Cow::Owned(v), g)
            };
            let (taps, order) = taps_stride1_transposed(k, spec.dilation, dzg.pad);
            let packed = Packed::transposed(w, c_out, c_in, [k, k], &order);
            let pass = Pass {
                src: &dzp,
                src_plane: dzg,
                row_step: 1,
                taps: &taps,
                weights: &packed,
            };
            pass.run(&mut dx, xg, &Epilogue::default(), false);
        }
        dx
    } else {
        Vec::new()
    };
    (dx, dw)
}

#[backend_extension(Flex, Autodiff)]
pub trait EngineOps: Backend {
    /// Convolution (with bias), batch normalisation, ReLU (`norm.relu`):
    /// `x [B, Ci, H + 2, W + 2]` (border 1), `weight [Co, Ci, k, k]`, `bias`, `gamma`, `beta [Co]`
    /// -> `[B, Co, Ho + 2, Wo + 2]`.
    fn conv_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        conv: ConvSpec,
        norm: Arc<NormSpec>,
    ) -> FloatTensor<Self>;

    /// Convolution with bias, no border on the output: `x [B, Ci, H + 2, W + 2]` ->
    /// `[B, Co, Ho, Wo]` (a head's logits).
    fn conv_head(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        conv: ConvSpec,
    ) -> FloatTensor<Self>;

    /// Batch normalisation and ReLU alone, on padded planes `[B, C, H + 2, W + 2]` or on rows
    /// `[n, C]` (`rows`).
    fn norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        norm: Arc<NormSpec>,
        rows: bool,
    ) -> FloatTensor<Self>;

    /// Bilinear resize of padded planes to `size` (height, width), border kept.
    fn resize_bilinear(x: FloatTensor<Self>, size: [usize; 2], align_corners: bool) -> FloatTensor<Self>;

    /// Rows `[P, C]` into padded planes `[B, C, H + 2, W + 2]` (`shape` = B, H, W): row `p` goes
    /// to cell `cells[p] = b * H * W + x * W + y`; cells no row names are zero.
    fn scatter_rows(rows: FloatTensor<Self>, cells: Arc<Vec<u32>>, shape: [usize; 3]) -> FloatTensor<Self>;
}

fn layout(shape: &[usize], rows: bool) -> Layout {
    if rows {
        assert_eq!(shape.len(), 2, "rows are [n, c]");
        Layout::Rows {
            n: shape[0],
            c: shape[1],
        }
    } else {
        Layout::Planes(Plane::of_shape(shape, PAD))
    }
}

impl EngineOps for Flex {
    fn conv_norm(
        x: FlexTensor,
        weight: FlexTensor,
        bias: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        conv: ConvSpec,
        norm: Arc<NormSpec>,
    ) -> FlexTensor {
        let xg = Plane::of_shape(&dims(&x), PAD);
        let c_out = dims(&weight)[0];
        let (rm, rv) = norm.running.as_ref().expect("inference needs the running statistics");
        let (bias, gamma, beta) = (values(&bias), values(&gamma), values(&beta));
        let (scale, shift) = norm::folded(&gamma, &beta, rm, rv, Some(&bias), norm.epsilon);
        let src = source(&x, xg, conv);
        let og = conv.output(xg, c_out, PAD);
        let epi = Epilogue {
            scale: Some(&scale),
            shift: Some(&shift),
            relu: norm.relu,
        };
        let (out, _) = profile::time(
            || format!("conv_norm infer {xg:?} -> {c_out}"),
            || convolve(&src, &values(&weight), c_out, conv.stride, og, &epi, false),
        );
        tensor(out, og.shape().to_vec())
    }

    fn conv_head(x: FlexTensor, weight: FlexTensor, bias: FlexTensor, conv: ConvSpec) -> FlexTensor {
        let xg = Plane::of_shape(&dims(&x), PAD);
        let c_out = dims(&weight)[0];
        let src = source(&x, xg, conv);
        let og = conv.output(xg, c_out, 0);
        let bias = values(&bias);
        let epi = Epilogue {
            shift: Some(&bias),
            ..Default::default()
        };
        let (out, _) = convolve(&src, &values(&weight), c_out, conv.stride, og, &epi, false);
        tensor(out, og.shape().to_vec())
    }

    fn norm_relu(x: FlexTensor, gamma: FlexTensor, beta: FlexTensor, norm: Arc<NormSpec>, rows: bool) -> FlexTensor {
        let shape = dims(&x);
        let l = layout(&shape, rows);
        let (rm, rv) = norm.running.as_ref().expect("inference needs the running statistics");
        let (scale, shift) = norm::folded(&values(&gamma), &values(&beta), rm, rv, None, norm.epsilon);
        let mut out = vec![0.0f32; l.len()];
        norm::affine(&values(&x), l, &scale, &shift, norm.relu, &mut out);
        tensor(out, shape)
    }

    fn resize_bilinear(x: FlexTensor, size: [usize; 2], align_corners: bool) -> FlexTensor {
        let xg = Plane::of_shape(&dims(&x), PAD);
        let yg = Plane::new(xg.batch, xg.channels, size[0], size[1], PAD);
        let mut y = vec![0.0f32; yg.len()];
        resize::forward(&values(&x), xg, &mut y, yg, align_corners);
        tensor(y, yg.shape().to_vec())
    }

    fn scatter_rows(rows: FlexTensor, cells: Arc<Vec<u32>>, shape: [usize; 3]) -> FlexTensor {
        let rs = dims(&rows);
        assert_eq!(rs, [cells.len(), rs[1]], "one cell per row");
        let [b, h, w] = shape;
        let c = rs[1];
        let g = Plane::new(b, c, h, w, PAD);
        let mut out = vec![0.0f32; g.len()];
        let v = values(&rows);
        for (p, &cell) in cells.iter().enumerate() {
            let cell = cell as usize;
            let (bi, x, y) = (cell / (h * w), (cell / w) % h, cell % w);
            for ch in 0..c {
                out[g.at(bi, ch, x, y)] = v[p * c + ch];
            }
        }
        tensor(out, g.shape().to_vec())
    }
}

/// What the backward of [`EngineOps::conv_norm`] keeps.
#[derive(Debug)]
struct ConvNormState {
    core: ConvCore,
    z: Vec<f32>,
    zg: Plane,
    stats: BatchStats,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    relu: bool,
}

/// What the backward of [`EngineOps::conv_head`] keeps.
#[derive(Debug)]
struct HeadState {
    core: ConvCore,
    zg: Plane,
}

/// What a convolution's backward needs: its source, input geometry and weights.
#[derive(Debug)]
struct ConvCore {
    src: Source,
    xg: Plane,
    weight: Vec<f32>,
    c_out: usize,
    conv: ConvSpec,
}

/// What the backward of [`EngineOps::norm_relu`] keeps.
#[derive(Debug)]
struct NormState {
    z: Vec<f32>,
    layout: Layout,
    shape: Vec<usize>,
    stats: BatchStats,
    gamma: Vec<f32>,
    beta: Vec<f32>,
    relu: bool,
}

fn register(grads: &mut Gradients, node: Option<burn::backend::autodiff::NodeId>, data: Vec<f32>, shape: Vec<usize>) {
    if let Some(id) = node {
        grads.register::<Flex>(id, tensor(data, shape));
    }
}

impl<C: CheckpointStrategy> EngineOps for Autodiff<Flex, C> {
    fn conv_norm(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        conv: ConvSpec,
        norm_spec: Arc<NormSpec>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct ConvNorm;

        impl Backward<Flex, 5> for ConvNorm {
            type State = Arc<ConvNormState>;

            fn backward(self, ops: Ops<Self::State, 5>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let s = ops.state;
                let [nx, nw, nb, ng, nbeta] = ops.parents.map(|p| p.map(|n| n.id));
                let da = grads.consume::<Flex>(&ops.node);
                let g = profile::time(
                    || format!("conv_norm bwd norm {:?}", s.zg),
                    || {
                        norm::backward(
                            &s.z,
                            &values(&da),
                            Layout::Planes(s.zg),
                            &s.stats,
                            &s.gamma,
                            &s.beta,
                            s.relu,
                        )
                    },
                );
                let (dx, dw) = conv_backward(&s.core, &g.dz, s.zg, nx.is_some(), nw.is_some());
                let k = s.core.conv.kernel;
                register(grads, nx, dx, s.core.xg.shape().to_vec());
                register(grads, nw, dw, vec![s.core.c_out, s.core.xg.channels, k, k]);
                register(grads, nb, g.dbias, vec![s.core.c_out]);
                register(grads, ng, g.dgamma, vec![s.core.c_out]);
                register(grads, nbeta, g.dbeta, vec![s.core.c_out]);
            }
        }

        let guards = [x.node(), weight.node(), bias.node(), gamma.node(), beta.node()];
        let (x, w, b, ga, be) = (
            x.into_primitive(),
            weight.into_primitive(),
            bias.into_primitive(),
            gamma.into_primitive(),
            beta.into_primitive(),
        );
        let xg = Plane::of_shape(&dims(&x), PAD);
        let c_out = dims(&w)[0];
        let src = profile::time(|| format!("conv_norm fwd source {xg:?}"), || source(&x, xg, conv));
        let zg = conv.output(xg, c_out, PAD);
        let (weight, bias) = (values(&w).into_owned(), values(&b).into_owned());
        let epi = Epilogue {
            shift: Some(&bias),
            ..Default::default()
        };
        let (z, m) = profile::time(
            || format!("conv_norm fwd conv {xg:?} -> {c_out} s{}", conv.stride),
            || convolve(&src, &weight, c_out, conv.stride, zg, &epi, true),
        );
        let stats = BatchStats::from_moments(&m.expect("moments"), norm_spec.epsilon);
        *norm_spec.batch.lock().expect("batch statistics") = Some((stats.mean.clone(), stats.var.clone()));
        let (gamma, beta) = (values(&ga).into_owned(), values(&be).into_owned());
        let (scale, shift) = stats.affine(&gamma, &beta);
        let mut a = vec![0.0f32; zg.len()];
        profile::time(
            || format!("conv_norm fwd affine {zg:?}"),
            || norm::affine(&z, Layout::Planes(zg), &scale, &shift, norm_spec.relu, &mut a),
        );
        let out = tensor(a, zg.shape().to_vec());
        match ConvNorm.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let state = ConvNormState {
                    core: ConvCore {
                        src,
                        xg,
                        weight,
                        c_out,
                        conv,
                    },
                    z,
                    zg,
                    stats,
                    gamma,
                    beta,
                    relu: norm_spec.relu,
                };
                prep.finish(Arc::new(state), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn conv_head(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        conv: ConvSpec,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Head;

        impl Backward<Flex, 3> for Head {
            type State = Arc<HeadState>;

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let s = ops.state;
                let [nx, nw, nb] = ops.parents.map(|p| p.map(|n| n.id));
                let dz = grads.consume::<Flex>(&ops.node);
                let dz = values(&dz);
                let db = norm::channel_sums(&dz, Layout::Planes(s.zg));
                let (dx, dw) = conv_backward(&s.core, &dz, s.zg, nx.is_some(), nw.is_some());
                let k = s.core.conv.kernel;
                register(grads, nx, dx, s.core.xg.shape().to_vec());
                register(grads, nw, dw, vec![s.core.c_out, s.core.xg.channels, k, k]);
                register(grads, nb, db, vec![s.core.c_out]);
            }
        }

        let guards = [x.node(), weight.node(), bias.node()];
        let (x, w, b) = (x.into_primitive(), weight.into_primitive(), bias.into_primitive());
        let out = <Flex as EngineOps>::conv_head(x.clone(), w.clone(), b, conv);
        match Head.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let xg = Plane::of_shape(&dims(&x), PAD);
                let c_out = dims(&w)[0];
                let state = HeadState {
                    core: ConvCore {
                        src: source(&x, xg, conv),
                        xg,
                        weight: values(&w).into_owned(),
                        c_out,
                        conv,
                    },
                    zg: conv.output(xg, c_out, 0),
                };
                prep.finish(Arc::new(state), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn norm_relu(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        norm_spec: Arc<NormSpec>,
        rows: bool,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct NormRelu;

        impl Backward<Flex, 3> for NormRelu {
            type State = Arc<NormState>;

            fn backward(self, ops: Ops<Self::State, 3>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let s = ops.state;
                let [nx, ng, nb] = ops.parents.map(|p| p.map(|n| n.id));
                let da = grads.consume::<Flex>(&ops.node);
                let _t = profile::Timer::new(|| format!("norm bwd {:?}", s.shape));
                let g = norm::backward(&s.z, &values(&da), s.layout, &s.stats, &s.gamma, &s.beta, s.relu);
                let c = s.gamma.len();
                register(grads, nx, g.dz, s.shape.clone());
                register(grads, ng, g.dgamma, vec![c]);
                register(grads, nb, g.dbeta, vec![c]);
            }
        }

        let guards = [x.node(), gamma.node(), beta.node()];
        let (x, ga, be) = (x.into_primitive(), gamma.into_primitive(), beta.into_primitive());
        let shape = dims(&x);
        let l = layout(&shape, rows);
        let _t = profile::Timer::new(|| format!("norm fwd {shape:?}"));
        let z = values(&x).into_owned();
        let stats = BatchStats::from_moments(&norm::moments(&z, l), norm_spec.epsilon);
        *norm_spec.batch.lock().expect("batch statistics") = Some((stats.mean.clone(), stats.var.clone()));
        let (gamma, beta) = (values(&ga).into_owned(), values(&be).into_owned());
        let (scale, shift) = stats.affine(&gamma, &beta);
        let mut a = vec![0.0f32; l.len()];
        norm::affine(&z, l, &scale, &shift, norm_spec.relu, &mut a);
        let out = tensor(a, shape.clone());
        match NormRelu.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => {
                let state = NormState {
                    z,
                    layout: l,
                    shape,
                    stats,
                    gamma,
                    beta,
                    relu: norm_spec.relu,
                };
                prep.finish(Arc::new(state), out)
            }
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn resize_bilinear(x: FloatTensor<Self>, size: [usize; 2], align_corners: bool) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Resize;

        impl Backward<Flex, 1> for Resize {
            type State = (Plane, Plane, bool);

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let (xg, yg, align) = ops.state;
                let [nx] = ops.parents.map(|p| p.map(|n| n.id));
                let dy = grads.consume::<Flex>(&ops.node);
                if nx.is_some() {
                    let mut dx = vec![0.0f32; xg.len()];
                    resize::backward(&values(&dy), yg, &mut dx, xg, align);
                    register(grads, nx, dx, xg.shape().to_vec());
                }
            }
        }

        let guards = [x.node()];
        let x = x.into_primitive();
        let xg = Plane::of_shape(&dims(&x), PAD);
        let yg = Plane::new(xg.batch, xg.channels, size[0], size[1], PAD);
        let out = <Flex as EngineOps>::resize_bilinear(x, size, align_corners);
        match Resize.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((xg, yg, align_corners), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }

    fn scatter_rows(rows: FloatTensor<Self>, cells: Arc<Vec<u32>>, shape: [usize; 3]) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct Scatter;

        impl Backward<Flex, 1> for Scatter {
            type State = (Arc<Vec<u32>>, Plane);

            fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let (cells, g) = ops.state;
                let [nr] = ops.parents.map(|p| p.map(|n| n.id));
                let dy = grads.consume::<Flex>(&ops.node);
                if nr.is_some() {
                    let dy = values(&dy);
                    let (h, w, c) = (g.height, g.width, g.channels);
                    let mut dr = vec![0.0f32; cells.len() * c];
                    for (p, &cell) in cells.iter().enumerate() {
                        let cell = cell as usize;
                        let (bi, x, y) = (cell / (h * w), (cell / w) % h, cell % w);
                        for ch in 0..c {
                            dr[p * c + ch] = dy[g.at(bi, ch, x, y)];
                        }
                    }
                    register(grads, nr, dr, vec![cells.len(), c]);
                }
            }
        }

        let guards = [rows.node()];
        let rows = rows.into_primitive();
        let c = dims(&rows)[1];
        let g = Plane::new(shape[0], c, shape[1], shape[2], PAD);
        let out = <Flex as EngineOps>::scatter_rows(rows, cells.clone(), shape);
        match Scatter.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((cells, g), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}
