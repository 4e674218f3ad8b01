//! The sparse engine's AVX-512 kernels: gather, GEMM and scatter fused in registers, with no
//! temporary buffers. For one kernel offset, a tile of `R` rulebook pairs computes
//! `x[in_r] W_k` (`R` rows x the output channels, as vectors) by broadcasting input values
//! and loading weight rows, then adds the tile into the output rows `out_r`. Within one
//! offset every output row appears at most once (the rulebook invariant), so tiles of one
//! offset run in parallel; offsets run one after another.
//!
//! The weight gradient `dW_k = sum_r x[in_r]^T dout[out_r]` accumulates a tile of input
//! channels x output vectors over all pairs of an offset; offsets run in parallel, each summed
//! in pair order (deterministic).
#![allow(unsafe_code)]

use rayon::prelude::*;

use crate::nn::sparse::Rulebook;

/// Accumulator registers a tile uses.
const ACC: usize = 24;
use crate::nn::engine::conv::LANES;
/// Pairs per parallel work item.
const CHUNK: usize = 512;

/// True when these kernels run (AVX-512F present, `UFO_ENGINE_PORTABLE` unset).
pub fn available() -> bool {
    crate::nn::engine::conv::uses_avx512()
}

#[derive(Clone, Copy)]
struct Ptr(*mut f32);
unsafe impl Send for Ptr {}
unsafe impl Sync for Ptr {}

/// `out[outs[r]] += x[ins[r]] W_k` for every offset `k`: `x [n_in, c_in]`, `w [K, c_in, c_out]`,
/// `out [n_out, c_out]` (zero on entry). With `transpose`, the roles of the rulebook's inputs
/// and outputs swap and `w` is used as `W_k^T` (the input gradient).
pub fn gather_gemm_scatter(
    x: &[f32],
    w: &[f32],
    c_in: usize,
    c_out: usize,
    rules: &Rulebook,
    transpose: bool,
    out: &mut [f32],
) {
    assert!(available());
    // Weights as [K][c_in][c_out] rows of the output's channels (transposed when asked).
    let wk: Vec<f32> = if transpose {
        // Forward weights are [K][c_out_fwd = c_in here][c_in_fwd = c_out here].
        let mut t = vec![0.0f32; w.len()];
        for k in 0..rules.offsets() {
            for i in 0..c_in {
                for o in 0..c_out {
                    t[(k * c_in + i) * c_out + o] = w[(k * c_out + o) * c_in + i];
                }
            }
        }
        t
    } else {
        w.to_vec()
    };
    let ptr = Ptr(out.as_mut_ptr());
    for k in 0..rules.offsets() {
        let (ins, outs) = if transpose {
            (&rules.outputs[k], &rules.inputs[k])
        } else {
            (&rules.inputs[k], &rules.outputs[k])
        };
        if ins.is_empty() {
            continue;
        }
        let wk = &wk[k * c_in * c_out..(k + 1) * c_in * c_out];
        ins.par_chunks(CHUNK).zip(outs.par_chunks(CHUNK)).for_each(|(i, o)| {
            let p = ptr;
            // SAFETY: AVX-512F is present (asserted); outputs of one offset are distinct rows
            // (rulebook invariant), so no two items write the same row.
            unsafe { avx512::tiles(x, wk, c_in, c_out, i, o, p.0) };
        });
    }
}

/// `dW_k = sum_r x[ins_r]^T dout[outs_r]`: `[K, c_in, c_out]`.
pub fn weight_grad(x: &[f32], dout: &[f32], c_in: usize, c_out: usize, rules: &Rulebook) -> Vec<f32> {
    assert!(available());
    let per: Vec<Vec<f32>> = (0..rules.offsets())
        .into_par_iter()
        .map(|k| {
            let mut g = vec![0.0f32; c_in * c_out];
            if !rules.inputs[k].is_empty() {
                // SAFETY: AVX-512F is present (asserted).
                unsafe { avx512::weight_grad(x, dout, c_in, c_out, &rules.inputs[k], &rules.outputs[k], &mut g) };
            }
            g
        })
        .collect();
    per.concat()
}

#[allow(clippy::needless_range_loop)] // index loops over register arrays unroll to straight-line FMAs
mod avx512 {
    use std::arch::x86_64::*;

    use super::*;
    use crate::nn::engine::conv::mask;

    /// All tiles of one chunk of pairs, dispatched on the output's vector count.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn tiles(
        x: &[f32],
        w: &[f32],
        c_in: usize,
        c_out: usize,
        ins: &[u32],
        outs: &[u32],
        out: *mut f32,
    ) {
        let nv = c_out.div_ceil(LANES);
        unsafe {
            match nv {
                1 => run::<1, 24>(x, w, c_in, c_out, ins, outs, out),
                2 => run::<2, 12>(x, w, c_in, c_out, ins, outs, out),
                3 => run::<3, 8>(x, w, c_in, c_out, ins, outs, out),
                4 => run::<4, 6>(x, w, c_in, c_out, ins, outs, out),
                5 | 6 => run::<6, 4>(x, w, c_in, c_out, ins, outs, out),
                7 | 8 => run::<8, 3>(x, w, c_in, c_out, ins, outs, out),
                _ => {
                    // Wider outputs: 8 vectors at a time.
                    for v0 in (0..nv).step_by(8) {
                        let part = (c_out - v0 * LANES).min(8 * LANES);
                        run_part::<8, 3>(x, w, c_in, c_out, v0 * LANES, part, ins, outs, out);
                    }
                }
            }
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn run<const NV: usize, const R: usize>(
        x: &[f32],
        w: &[f32],
        c_in: usize,
        c_out: usize,
        ins: &[u32],
        outs: &[u32],
        out: *mut f32,
    ) {
        unsafe { run_part::<NV, R>(x, w, c_in, c_out, 0, c_out, ins, outs, out) }
    }

    /// Output channels `o0 .. o0 + width` of the pairs, `R` pairs a tile.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::too_many_arguments)] // operands, the channel window and the pairs; hot path
    unsafe fn run_part<const NV: usize, const R: usize>(
        x: &[f32],
        w: &[f32],
        c_in: usize,
        c_out: usize,
        o0: usize,
        width: usize,
        ins: &[u32],
        outs: &[u32],
        out: *mut f32,
    ) {
        debug_assert!(NV * R <= ACC);
        let last = mask(width - (width.div_ceil(LANES) - 1) * LANES);
        let nv = width.div_ceil(LANES);
        let masks: [__mmask16; NV] = std::array::from_fn(|v| {
            if v + 1 < nv {
                0xffff
            } else if v + 1 == nv {
                last
            } else {
                0
            }
        });
        let xp = x.as_ptr();
        let wp = unsafe { w.as_ptr().add(o0) };
        let mut r0 = 0;
        while r0 < ins.len() {
            let n = (ins.len() - r0).min(R);
            let rows: [*const f32; R] =
                std::array::from_fn(|r| unsafe { xp.add(ins[r0 + r.min(n - 1)] as usize * c_in) });
            let mut acc = [[_mm512_setzero_ps(); NV]; R];
            for ci in 0..c_in {
                let wr = unsafe { wp.add(ci * c_out) };
                let wv: [__m512; NV] =
                    std::array::from_fn(|v| unsafe { _mm512_maskz_loadu_ps(masks[v], wr.add(v * LANES)) });
                for r in 0..R {
                    let b = _mm512_set1_ps(unsafe { *rows[r].add(ci) });
                    for v in 0..NV {
                        acc[r][v] = _mm512_fmadd_ps(b, wv[v], acc[r][v]);
                    }
                }
            }
            for (r, a) in acc.iter().enumerate().take(n) {
                let dst = unsafe { out.add(outs[r0 + r] as usize * c_out + o0) };
                for v in 0..NV {
                    if masks[v] == 0 {
                        continue;
                    }
                    let d = unsafe { dst.add(v * LANES) };
                    let cur = unsafe { _mm512_maskz_loadu_ps(masks[v], d) };
                    unsafe { _mm512_mask_storeu_ps(d, masks[v], _mm512_add_ps(cur, a[v])) };
                }
            }
            r0 += n;
        }
    }

    /// One offset's weight gradient, dispatched on the output's vector count.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn weight_grad(
        x: &[f32],
        dout: &[f32],
        c_in: usize,
        c_out: usize,
        ins: &[u32],
        outs: &[u32],
        g: &mut [f32],
    ) {
        let nv_all = c_out.div_ceil(LANES);
        unsafe {
            match nv_all {
                1 => grad_part::<1, 24>(x, dout, c_in, c_out, 0, ins, outs, g),
                2 => grad_part::<2, 12>(x, dout, c_in, c_out, 0, ins, outs, g),
                3 => grad_part::<3, 8>(x, dout, c_in, c_out, 0, ins, outs, g),
                _ => {
                    for v0 in (0..nv_all).step_by(4) {
                        grad_part::<4, 6>(x, dout, c_in, c_out, v0, ins, outs, g);
                    }
                }
            }
        }
    }

    /// Output vectors `v0 .. v0 + NV` of one offset's weight gradient, `CI` input channels a tile.
    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::too_many_arguments)] // operands, the window and the pairs; hot path
    unsafe fn grad_part<const NV: usize, const CI: usize>(
        x: &[f32],
        dout: &[f32],
        c_in: usize,
        c_out: usize,
        v0: usize,
        ins: &[u32],
        outs: &[u32],
        g: &mut [f32],
    ) {
        let masks: [__mmask16; NV] = std::array::from_fn(|v| {
            let start = (v0 + v) * LANES;
            if start >= c_out { 0 } else { mask(c_out - start) }
        });
        for ci0 in (0..c_in).step_by(CI) {
            let nci = (c_in - ci0).min(CI);
            let mut acc = [[_mm512_setzero_ps(); NV]; CI];
            for (&i, &o) in ins.iter().zip(outs) {
                let xr = unsafe { x.as_ptr().add(i as usize * c_in + ci0) };
                let dr = unsafe { dout.as_ptr().add(o as usize * c_out + v0 * LANES) };
                let dv: [__m512; NV] =
                    std::array::from_fn(|v| unsafe { _mm512_maskz_loadu_ps(masks[v], dr.add(v * LANES)) });
                for (c, row) in acc.iter_mut().enumerate() {
                    // Channels past c_in read the row's next values: computed, never stored.
                    let b = _mm512_set1_ps(unsafe { *xr.add(c.min(nci - 1)) });
                    for v in 0..NV {
                        row[v] = _mm512_fmadd_ps(b, dv[v], row[v]);
                    }
                }
            }
            for (c, row) in acc.iter().enumerate().take(nci) {
                let dst = unsafe { g.as_mut_ptr().add((ci0 + c) * c_out + v0 * LANES) };
                for v in 0..NV {
                    if masks[v] != 0 {
                        unsafe { _mm512_mask_storeu_ps(dst.add(v * LANES), masks[v], row[v]) };
                    }
                }
            }
        }
    }
}
