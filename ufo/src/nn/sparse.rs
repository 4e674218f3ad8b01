//! The sparse 3D engine of the fusion network: active voxel sets, hash-based rulebooks (per
//! kernel offset, the input/output row pairs) and one custom burn op, gather-GEMM-scatter, with
//! its own backward.
//!
//! Written by hand because no maintained Rust crate does sparse convolution (spconv, MinkowskiEngine
//! and torchsparse are CUDA/PyTorch). Every sparse layer is the same op with a different rulebook:
//! - submanifold conv (SubMConv, 3x3x3): output set = input set;
//! - strided conv (SparseConv, kernel 2, stride 2): output set = the occupied coarse voxels;
//! - inverse conv: the strided conv's rulebook transposed, which restores the fine set exactly;
//! - BEV compression: one "offset" per height level, output = the occupied (x, y) pillars, which
//!   computes the first 2D layer over C x D channels without a dense (H, W, C x D) tensor.
//!
//! Invariant of every rulebook built here: within one kernel offset, each input row and each
//! output row appears at most once. The op relies on it to scatter rows in parallel.
//!
//! The one module with `unsafe`: the GEMM call (raw pointers with strides) and the parallel
//! scatter into disjoint rows.
#![allow(unsafe_code)]

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};
use std::sync::Arc;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, Backend, Flex, backend_extension};
use burn::prelude::*;
use burn::tensor::DType;
use rayon::prelude::*;

/// A voxel coordinate: batch, x (row), y (column), z (height level).
pub type Coord = [i32; 4];

/// Multiplicative hashing of a packed coordinate (SipHash costs more than the convolution's
/// gathers at these sizes).
#[derive(Default)]
pub struct CoordHasher(u64);

impl Hasher for CoordHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, _bytes: &[u8]) {
        unreachable!("CoordHasher only hashes u64 keys");
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (v ^ (v >> 29)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
}

type CoordMap = HashMap<u64, u32, BuildHasherDefault<CoordHasher>>;

fn pack(c: Coord) -> u64 {
    // 8 bits of batch, 20 bits each of x and y, 16 of z: coordinates are offset so that the
    // -1 neighbours of voxel 0 stay representable.
    let o = |v: i32, bits: u32| ((v + 1) as u64) & ((1u64 << bits) - 1);
    (o(c[0], 8) << 56) | (o(c[1], 20) << 36) | (o(c[2], 20) << 16) | o(c[3], 16)
}

/// An active set of voxels with a coordinate index.
#[derive(Clone, Debug)]
pub struct ActiveSet {
    pub coords: Vec<Coord>,
    index: CoordMap,
}

impl ActiveSet {
    /// Indexes `coords` (which must be distinct).
    pub fn new(coords: Vec<Coord>) -> ActiveSet {
        let mut index = CoordMap::with_capacity_and_hasher(coords.len() * 2, Default::default());
        for (i, &c) in coords.iter().enumerate() {
            let previous = index.insert(pack(c), i as u32);
            debug_assert!(previous.is_none(), "duplicate voxel {c:?}");
        }
        ActiveSet { coords, index }
    }

    pub fn len(&self) -> usize {
        self.coords.len()
    }

    pub fn is_empty(&self) -> bool {
        self.coords.is_empty()
    }

    /// Row of a voxel, if active.
    pub fn find(&self, c: Coord) -> Option<u32> {
        if c[1] < 0 || c[2] < 0 || c[3] < 0 {
            return None;
        }
        self.index.get(&pack(c)).copied()
    }
}

/// Per kernel offset, the (input row, output row) pairs of a sparse layer.
#[derive(Clone, Debug, PartialEq)]
pub struct Rulebook {
    pub n_in: usize,
    pub n_out: usize,
    /// `inputs[k][r]` feeds `outputs[k][r]` through the weights of offset `k`.
    pub inputs: Vec<Vec<u32>>,
    pub outputs: Vec<Vec<u32>>,
}

impl Rulebook {
    /// Kernel offsets (the weights' first dimension).
    pub fn offsets(&self) -> usize {
        self.inputs.len()
    }

    /// Pairs over all offsets.
    pub fn pairs(&self) -> usize {
        self.inputs.iter().map(Vec::len).sum()
    }

    /// The same pairs with inputs and outputs swapped: the inverse (transposed) convolution.
    pub fn transposed(&self) -> Rulebook {
        Rulebook {
            n_in: self.n_out,
            n_out: self.n_in,
            inputs: self.outputs.clone(),
            outputs: self.inputs.clone(),
        }
    }

    /// Submanifold 3x3x3 convolution on `set`: output row = input row set; offsets ordered
    /// dx, dy, dz from -1 to 1 (dz fastest).
    pub fn submanifold(set: &ActiveSet) -> Rulebook {
        let offsets: Vec<[i32; 3]> = (-1..=1)
            .flat_map(|dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| [dx, dy, dz])))
            .collect();
        let per: Vec<(Vec<u32>, Vec<u32>)> = offsets
            .par_iter()
            .map(|o| {
                let (mut ins, mut outs) = (Vec::new(), Vec::new());
                for (out, c) in set.coords.iter().enumerate() {
                    if let Some(i) = set.find([c[0], c[1] + o[0], c[2] + o[1], c[3] + o[2]]) {
                        ins.push(i);
                        outs.push(out as u32);
                    }
                }
                (ins, outs)
            })
            .collect();
        let (inputs, outputs) = per.into_iter().unzip();
        Rulebook {
            n_in: set.len(),
            n_out: set.len(),
            inputs,
            outputs,
        }
    }

    /// Strided convolution, kernel 2, stride 2: the coarse set (in order of first occurrence)
    /// and the rulebook; offset index = 4 (x & 1) + 2 (y & 1) + (z & 1).
    pub fn downsample(set: &ActiveSet) -> (ActiveSet, Rulebook) {
        let mut coarse = Vec::new();
        let mut index = CoordMap::with_capacity_and_hasher(set.len(), Default::default());
        let mut inputs = vec![Vec::new(); 8];
        let mut outputs = vec![Vec::new(); 8];
        for (i, c) in set.coords.iter().enumerate() {
            let cc = [c[0], c[1] >> 1, c[2] >> 1, c[3] >> 1];
            let next = coarse.len() as u32;
            let o = *index.entry(pack(cc)).or_insert_with(|| {
                coarse.push(cc);
                next
            });
            let k = (((c[1] & 1) << 2) | ((c[2] & 1) << 1) | (c[3] & 1)) as usize;
            inputs[k].push(i as u32);
            outputs[k].push(o);
        }
        let rules = Rulebook {
            n_in: set.len(),
            n_out: coarse.len(),
            inputs,
            outputs,
        };
        (ActiveSet { coords: coarse, index }, rules)
    }

    /// BEV compression: voxels to their (batch, x, y) pillar, one offset per height level
    /// `0..depth`. Returns the pillars as (batch, x, y) and the rulebook.
    pub fn pillars(set: &ActiveSet, depth: usize) -> (Vec<[i32; 3]>, Rulebook) {
        let mut pillars = Vec::new();
        let mut index = CoordMap::with_capacity_and_hasher(set.len(), Default::default());
        let mut inputs = vec![Vec::new(); depth];
        let mut outputs = vec![Vec::new(); depth];
        for (i, c) in set.coords.iter().enumerate() {
            let z = c[3] as usize;
            assert!(z < depth, "voxel height level {z} outside 0..{depth}");
            let next = pillars.len() as u32;
            let o = *index.entry(pack([c[0], c[1], c[2], 0])).or_insert_with(|| {
                pillars.push([c[0], c[1], c[2]]);
                next
            });
            inputs[z].push(i as u32);
            outputs[z].push(o);
        }
        let rules = Rulebook {
            n_in: set.len(),
            n_out: pillars.len(),
            inputs,
            outputs,
        };
        (pillars, rules)
    }
}

/// The custom op: `out[o] += x[i] W[k]` over the rulebook's pairs.
#[backend_extension(Flex, Autodiff)]
pub trait SparseOps: Backend {
    /// `input [n_in, c_in]`, `weights [K, c_in, c_out]` -> `[n_out, c_out]`.
    fn gather_gemm_scatter(
        input: FloatTensor<Self>,
        weights: FloatTensor<Self>,
        rules: Arc<Rulebook>,
    ) -> FloatTensor<Self>;
}

/// Row-major f32 data of a flex tensor (a copy only when it is a strided view).
fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    assert_eq!(t.dtype(), DType::F32, "the sparse op runs in f32");
    match t.as_slice::<f32>() {
        Some(s) => std::borrow::Cow::Borrowed(s),
        None => std::borrow::Cow::Owned(t.to_contiguous().as_slice::<f32>().expect("contiguous tensor").to_vec()),
    }
}

fn dims(t: &FlexTensor) -> Vec<usize> {
    t.layout().shape().iter().copied().collect()
}

fn tensor(data: Vec<f32>, shape: Vec<usize>) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(data, shape))
}

/// A raw pointer that may cross threads: rows written through it are disjoint by the rulebook
/// invariant.
#[derive(Clone, Copy)]
struct RowsPtr(*mut f32);
unsafe impl Send for RowsPtr {}
unsafe impl Sync for RowsPtr {}

/// `c [m, n] (+)= a [m, k] b [k, n]`, with `a` read as its transpose when `a_t` (then `a` is
/// `[k, m]` row-major). The `gemm` crate's kernels, as burn's flex uses.
#[allow(clippy::too_many_arguments)] // a BLAS-style signature: sizes, then each operand
fn gemm(m: usize, n: usize, k: usize, c: &mut [f32], accumulate: bool, a: &[f32], a_t: bool, b: &[f32]) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(c.len() >= m * n && a.len() >= m * k && b.len() >= k * n);
    let (a_cs, a_rs) = if a_t { (m as isize, 1) } else { (1, k as isize) };
    let threads = rayon::current_num_threads();
    let par = if m * n * k > 1 << 18 && threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: the slices hold the m x k, k x n and m x n matrices at the given strides (asserted).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            1,
            n as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// Gathers `rows` of a `[_, c]` matrix.
fn gather(src: &[f32], c: usize, rows: &[u32]) -> Vec<f32> {
    let mut out = vec![0.0f32; rows.len() * c];
    out.par_chunks_mut(c.max(1) * 256).enumerate().for_each(|(chunk, dst)| {
        for (r, d) in dst.chunks_mut(c).enumerate() {
            let row = rows[chunk * 256 + r] as usize;
            d.copy_from_slice(&src[row * c..row * c + c]);
        }
    });
    out
}

/// `dst[rows[r]] += src[r]` (rows distinct).
fn scatter_add(dst: &mut [f32], c: usize, rows: &[u32], src: &[f32]) {
    let ptr = RowsPtr(dst.as_mut_ptr());
    let len = dst.len();
    src.par_chunks(c.max(1) * 256).enumerate().for_each(|(chunk, s)| {
        let p = ptr;
        for (r, v) in s.chunks(c).enumerate() {
            let row = rows[chunk * 256 + r] as usize;
            assert!(row * c + c <= len);
            // SAFETY: in bounds (asserted); rows are distinct within one offset, so no two
            // threads write the same row.
            let d = unsafe { std::slice::from_raw_parts_mut(p.0.add(row * c), c) };
            for (a, b) in d.iter_mut().zip(v) {
                *a += b;
            }
        }
    });
}

fn check(rules: &Rulebook, x_shape: &[usize], w_shape: &[usize]) -> (usize, usize) {
    assert_eq!(x_shape.len(), 2, "sparse features are [n, c]");
    assert_eq!(w_shape.len(), 3, "sparse weights are [K, c_in, c_out]");
    assert_eq!(x_shape[0], rules.n_in, "feature rows differ from the rulebook's inputs");
    assert_eq!(w_shape[0], rules.offsets(), "weight offsets differ from the rulebook's");
    assert_eq!(
        w_shape[1], x_shape[1],
        "weight input channels differ from the features'"
    );
    (w_shape[1], w_shape[2])
}

/// Forward on raw data.
fn forward_raw(x: &[f32], w: &[f32], c_in: usize, c_out: usize, rules: &Rulebook) -> Vec<f32> {
    let mut out = vec![0.0f32; rules.n_out * c_out];
    for k in 0..rules.offsets() {
        let (ins, outs) = (&rules.inputs[k], &rules.outputs[k]);
        if ins.is_empty() {
            continue;
        }
        let g = gather(x, c_in, ins);
        let mut prod = vec![0.0f32; ins.len() * c_out];
        gemm(
            ins.len(),
            c_out,
            c_in,
            &mut prod,
            false,
            &g,
            false,
            &w[k * c_in * c_out..(k + 1) * c_in * c_out],
        );
        scatter_add(&mut out, c_out, outs, &prod);
    }
    out
}

/// Backward on raw data: (d input, d weights).
#[allow(clippy::too_many_arguments)] // operands, sizes, rulebook and which gradients
fn backward_raw(
    x: &[f32],
    w: &[f32],
    grad: &[f32],
    c_in: usize,
    c_out: usize,
    rules: &Rulebook,
    want_x: bool,
    want_w: bool,
) -> (Vec<f32>, Vec<f32>) {
    let mut gx = if want_x {
        vec![0.0f32; rules.n_in * c_in]
    } else {
        Vec::new()
    };
    let mut gw = if want_w {
        vec![0.0f32; rules.offsets() * c_in * c_out]
    } else {
        Vec::new()
    };
    // W_k transposed, [c_out, c_in], for d input = d out W_k^T.
    for k in 0..rules.offsets() {
        let (ins, outs) = (&rules.inputs[k], &rules.outputs[k]);
        if ins.is_empty() {
            continue;
        }
        let wk = &w[k * c_in * c_out..(k + 1) * c_in * c_out];
        let g = gather(grad, c_out, outs);
        if want_x {
            let mut wt = vec![0.0f32; c_out * c_in];
            for i in 0..c_in {
                for o in 0..c_out {
                    wt[o * c_in + i] = wk[i * c_out + o];
                }
            }
            let mut prod = vec![0.0f32; ins.len() * c_in];
            gemm(ins.len(), c_in, c_out, &mut prod, false, &g, false, &wt);
            scatter_add(&mut gx, c_in, ins, &prod);
        }
        if want_w {
            let xg = gather(x, c_in, ins);
            gemm(
                c_in,
                c_out,
                ins.len(),
                &mut gw[k * c_in * c_out..(k + 1) * c_in * c_out],
                false,
                &xg,
                true,
                &g,
            );
        }
    }
    (gx, gw)
}

impl SparseOps for Flex {
    fn gather_gemm_scatter(
        input: FloatTensor<Self>,
        weights: FloatTensor<Self>,
        rules: Arc<Rulebook>,
    ) -> FloatTensor<Self> {
        let (c_in, c_out) = check(&rules, &dims(&input), &dims(&weights));
        let _t = crate::nn::engine::profile::Timer::new(|| format!("sparse fwd {c_in}->{c_out} k{}", rules.offsets()));
        if crate::nn::sparse_kernel::available() {
            let mut out = vec![0.0f32; rules.n_out * c_out];
            crate::nn::sparse_kernel::gather_gemm_scatter(
                &values(&input),
                &values(&weights),
                c_in,
                c_out,
                &rules,
                false,
                &mut out,
            );
            return tensor(out, vec![rules.n_out, c_out]);
        }
        let out = forward_raw(&values(&input), &values(&weights), c_in, c_out, &rules);
        tensor(out, vec![rules.n_out, c_out])
    }
}

impl<C: CheckpointStrategy> SparseOps for Autodiff<Flex, C> {
    fn gather_gemm_scatter(
        input: FloatTensor<Self>,
        weights: FloatTensor<Self>,
        rules: Arc<Rulebook>,
    ) -> FloatTensor<Self> {
        #[derive(Debug)]
        struct GatherGemmScatter;

        impl Backward<Flex, 2> for GatherGemmScatter {
            type State = (FlexTensor, FlexTensor, Arc<Rulebook>);

            fn backward(self, ops: Ops<Self::State, 2>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
                let (x, w, rules) = ops.state;
                let [node_x, node_w] = ops.parents;
                let grad = grads.consume::<Flex>(&ops.node);
                let (xs, ws) = (dims(&x), dims(&w));
                let _t =
                    crate::nn::engine::profile::Timer::new(|| format!("sparse bwd {}->{} k{}", ws[1], ws[2], ws[0]));
                let (gx, gw) = if crate::nn::sparse_kernel::available() {
                    let (xv, wv, gv) = (values(&x), values(&w), values(&grad));
                    let (c_in, c_out) = (ws[1], ws[2]);
                    let gx = if node_x.is_some() {
                        let mut gx = vec![0.0f32; rules.n_in * c_in];
                        crate::nn::sparse_kernel::gather_gemm_scatter(&gv, &wv, c_out, c_in, &rules, true, &mut gx);
                        gx
                    } else {
                        Vec::new()
                    };
                    let gw = if node_w.is_some() {
                        crate::nn::sparse_kernel::weight_grad(&xv, &gv, c_in, c_out, &rules)
                    } else {
                        Vec::new()
                    };
                    (gx, gw)
                } else {
                    backward_raw(
                        &values(&x),
                        &values(&w),
                        &values(&grad),
                        ws[1],
                        ws[2],
                        &rules,
                        node_x.is_some(),
                        node_w.is_some(),
                    )
                };
                if let Some(node) = node_x {
                    grads.register::<Flex>(node.id, tensor(gx, xs));
                }
                if let Some(node) = node_w {
                    grads.register::<Flex>(node.id, tensor(gw, ws));
                }
            }
        }

        let guards = [input.node(), weights.node()];
        let (x, w) = (input.into_primitive(), weights.into_primitive());
        let out = <Flex as SparseOps>::gather_gemm_scatter(x.clone(), w.clone(), rules.clone());
        match GatherGemmScatter.prepare::<C>(guards).compute_bound().stateful() {
            OpsKind::Tracked(prep) => prep.finish((x, w, rules), out),
            OpsKind::UnTracked(prep) => prep.finish(out),
        }
    }
}

/// The sparse layer on tensors: `input [n_in, c_in]`, `weights [K, c_in, c_out]` -> `[n_out, c_out]`.
pub fn sparse_conv(input: Tensor<2>, weights: Tensor<3>, rules: &Arc<Rulebook>) -> Tensor<2> {
    let out = <burn::backend::Dispatch as SparseOps>::gather_gemm_scatter(
        input.into_dispatch(),
        weights.into_dispatch(),
        rules.clone(),
    );
    Tensor::from_dispatch(out)
}

/// The same computation composed from framework primitives (select, matmul, select_assign):
/// the reference the custom op is tested and benchmarked against.
pub fn sparse_conv_composed(input: Tensor<2>, weights: Tensor<3>, rules: &Rulebook) -> Tensor<2> {
    let device = input.device();
    let [k, c_in, c_out] = weights.dims();
    let mut out = Tensor::<2>::zeros([rules.n_out, c_out], &device);
    for o in 0..k {
        if rules.inputs[o].is_empty() {
            continue;
        }
        let ins: Vec<i64> = rules.inputs[o].iter().map(|&v| v as i64).collect();
        let outs: Vec<i64> = rules.outputs[o].iter().map(|&v| v as i64).collect();
        let n = ins.len();
        let gathered = input
            .clone()
            .select(0, Tensor::<1, Int>::from_data(TensorData::new(ins, [n]), &device));
        let wk = weights
            .clone()
            .slice([o..o + 1, 0..c_in, 0..c_out])
            .reshape([c_in, c_out]);
        out = out.select_assign(
            0,
            Tensor::<1, Int>::from_data(TensorData::new(outs, [n]), &device),
            gathered.matmul(wk),
            burn::tensor::IndexingUpdateOp::Add,
        );
    }
    out
}
