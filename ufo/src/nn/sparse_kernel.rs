//! The sparse engine's SIMD kernels (AVX-512, and AVX2 + FMA on CPUs without it): gather,
//! GEMM and scatter fused in registers, with no temporary buffers. For one kernel offset, a tile of `R` rulebook pairs computes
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

use crate::nn::engine::conv::{Isa, isa};
use crate::nn::sparse::Rulebook;

/// Accumulator registers a tile uses.
const ACC: usize = 24;
use crate::nn::engine::conv::LANES;
/// Pairs per parallel work item.
const CHUNK: usize = 512;

/// True when these kernels run: the engine's instruction set ([`isa`]) is not the portable one.
pub fn available() -> bool {
    isa() != Isa::Portable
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
    gather_gemm_scatter_on(isa(), x, w, c_in, c_out, rules, transpose, out)
}

/// [`gather_gemm_scatter`] on the kernels of `isa` (a SIMD one of [`Isa::supported`]).
#[allow(clippy::too_many_arguments)] // the operation's operands and the kernels to run it on
pub fn gather_gemm_scatter_on(
    isa: Isa,
    x: &[f32],
    w: &[f32],
    c_in: usize,
    c_out: usize,
    rules: &Rulebook,
    transpose: bool,
    out: &mut [f32],
) {
    assert!(
        isa != Isa::Portable && Isa::supported().contains(&isa),
        "{isa:?}: no such kernels on this CPU"
    );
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
            // SAFETY: the CPU has the instructions of `isa` (asserted); outputs of one offset
            // are distinct rows (rulebook invariant), so no two items write the same row.
            unsafe {
                match isa {
                    Isa::Avx512 => avx512::tiles(x, wk, c_in, c_out, i, o, p.0),
                    _ => avx2::tiles(x, wk, c_in, c_out, i, o, p.0),
                }
            }
        });
    }
}

/// `dW_k = sum_r x[ins_r]^T dout[outs_r]`: `[K, c_in, c_out]`.
pub fn weight_grad(x: &[f32], dout: &[f32], c_in: usize, c_out: usize, rules: &Rulebook) -> Vec<f32> {
    weight_grad_on(isa(), x, dout, c_in, c_out, rules)
}

/// [`weight_grad`] on the kernels of `isa` (a SIMD one of [`Isa::supported`]).
pub fn weight_grad_on(isa: Isa, x: &[f32], dout: &[f32], c_in: usize, c_out: usize, rules: &Rulebook) -> Vec<f32> {
    assert!(
        isa != Isa::Portable && Isa::supported().contains(&isa),
        "{isa:?}: no such kernels on this CPU"
    );
    let per: Vec<Vec<f32>> = (0..rules.offsets())
        .into_par_iter()
        .map(|k| {
            let mut g = vec![0.0f32; c_in * c_out];
            if !rules.inputs[k].is_empty() {
                let (ins, outs) = (&rules.inputs[k], &rules.outputs[k]);
                // SAFETY: the CPU has the instructions of `isa` (asserted).
                unsafe {
                    match isa {
                        Isa::Avx512 => avx512::weight_grad(x, dout, c_in, c_out, ins, outs, &mut g),
                        _ => avx2::weight_grad(x, dout, c_in, c_out, ins, outs, &mut g),
                    }
                }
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

/// The AVX2 + FMA kernels: the AVX-512 ones on 8-lane vectors, with at most 12 accumulators
/// (16 registers), partial vectors through lane masks (written out, not generic: see
/// `engine::conv::avx2`).
#[allow(clippy::needless_range_loop)] // index loops over register arrays unroll to straight-line FMAs
mod avx2 {
    use std::arch::x86_64::*;

    use crate::nn::engine::conv::avx2::{L, lanes};

    /// All tiles of one chunk of pairs, dispatched on the output's vector count.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tiles(
        x: &[f32],
        w: &[f32],
        c_in: usize,
        c_out: usize,
        ins: &[u32],
        outs: &[u32],
        out: *mut f32,
    ) {
        let nv = c_out.div_ceil(L);
        let part = |v0: usize, n: usize| (v0 * L, (c_out - v0 * L).min(n * L));
        unsafe {
            match nv {
                1 => run_part::<1, 12>(x, w, c_in, c_out, part(0, 1), ins, outs, out),
                2 => run_part::<2, 6>(x, w, c_in, c_out, part(0, 2), ins, outs, out),
                3 => run_part::<3, 4>(x, w, c_in, c_out, part(0, 3), ins, outs, out),
                4 => run_part::<4, 3>(x, w, c_in, c_out, part(0, 4), ins, outs, out),
                5 | 6 => run_part::<6, 2>(x, w, c_in, c_out, part(0, 6), ins, outs, out),
                _ => {
                    // Wider outputs: 4 vectors at a time.
                    for v0 in (0..nv).step_by(4) {
                        run_part::<4, 3>(x, w, c_in, c_out, part(v0, 4), ins, outs, out);
                    }
                }
            }
        }
    }

    /// Output channels `o0 .. o0 + width` (`window`) of the pairs, `R` pairs a tile.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    #[allow(clippy::too_many_arguments)] // operands, the channel window and the pairs; hot path
    unsafe fn run_part<const NV: usize, const R: usize>(
        x: &[f32],
        w: &[f32],
        c_in: usize,
        c_out: usize,
        window: (usize, usize),
        ins: &[u32],
        outs: &[u32],
        out: *mut f32,
    ) {
        let (o0, width) = window;
        let nv = width.div_ceil(L);
        let full = lanes(L);
        let masks: [__m256i; NV] = std::array::from_fn(|v| {
            if v + 1 < nv {
                full
            } else if v + 1 == nv {
                lanes(width - (nv - 1) * L)
            } else {
                _mm256_setzero_si256()
            }
        });
        let xp = x.as_ptr();
        let wp = unsafe { w.as_ptr().add(o0) };
        let mut r0 = 0;
        while r0 < ins.len() {
            let n = (ins.len() - r0).min(R);
            let rows: [*const f32; R] =
                std::array::from_fn(|r| unsafe { xp.add(ins[r0 + r.min(n - 1)] as usize * c_in) });
            let mut acc = [[_mm256_setzero_ps(); NV]; R];
            for ci in 0..c_in {
                let wr = unsafe { wp.add(ci * c_out) };
                let wv: [__m256; NV] = std::array::from_fn(|v| unsafe {
                    if v + 1 < nv {
                        _mm256_loadu_ps(wr.add(v * L))
                    } else {
                        _mm256_maskload_ps(wr.add(v * L), masks[v])
                    }
                });
                for r in 0..R {
                    let b = _mm256_set1_ps(unsafe { *rows[r].add(ci) });
                    for v in 0..NV {
                        acc[r][v] = _mm256_fmadd_ps(b, wv[v], acc[r][v]);
                    }
                }
            }
            for (r, a) in acc.iter().enumerate().take(n) {
                let dst = unsafe { out.add(outs[r0 + r] as usize * c_out + o0) };
                for v in 0..NV.min(nv) {
                    let d = unsafe { dst.add(v * L) };
                    unsafe {
                        if v + 1 < nv {
                            _mm256_storeu_ps(d, _mm256_add_ps(_mm256_loadu_ps(d), a[v]));
                        } else {
                            let cur = _mm256_maskload_ps(d, masks[v]);
                            _mm256_maskstore_ps(d, masks[v], _mm256_add_ps(cur, a[v]));
                        }
                    }
                }
            }
            r0 += n;
        }
    }

    /// One offset's weight gradient, dispatched on the output's vector count.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn weight_grad(
        x: &[f32],
        dout: &[f32],
        c_in: usize,
        c_out: usize,
        ins: &[u32],
        outs: &[u32],
        g: &mut [f32],
    ) {
        let nv_all = c_out.div_ceil(L);
        unsafe {
            match nv_all {
                1 => grad_part::<1, 12>(x, dout, c_in, c_out, 0, ins, outs, g),
                2 => grad_part::<2, 6>(x, dout, c_in, c_out, 0, ins, outs, g),
                3 => grad_part::<3, 4>(x, dout, c_in, c_out, 0, ins, outs, g),
                _ => {
                    for v0 in (0..nv_all).step_by(4) {
                        grad_part::<4, 3>(x, dout, c_in, c_out, v0, ins, outs, g);
                    }
                }
            }
        }
    }

    /// Output vectors `v0 .. v0 + NV` of one offset's weight gradient, `CI` input channels a tile.
    #[target_feature(enable = "avx2,fma")]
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
        let masks: [__m256i; NV] = std::array::from_fn(|v| {
            let start = (v0 + v) * L;
            if start >= c_out {
                _mm256_setzero_si256()
            } else {
                lanes(c_out - start)
            }
        });
        let used: [bool; NV] = std::array::from_fn(|v| (v0 + v) * L < c_out);
        let whole: [bool; NV] = std::array::from_fn(|v| (v0 + v + 1) * L <= c_out);
        for ci0 in (0..c_in).step_by(CI) {
            let nci = (c_in - ci0).min(CI);
            let mut acc = [[_mm256_setzero_ps(); NV]; CI];
            for (&i, &o) in ins.iter().zip(outs) {
                let xr = unsafe { x.as_ptr().add(i as usize * c_in + ci0) };
                let dr = unsafe { dout.as_ptr().add(o as usize * c_out + v0 * L) };
                let dv: [__m256; NV] = std::array::from_fn(|v| unsafe {
                    if whole[v] {
                        _mm256_loadu_ps(dr.add(v * L))
                    } else {
                        _mm256_maskload_ps(dr.add(v * L), masks[v])
                    }
                });
                for (c, row) in acc.iter_mut().enumerate() {
                    // Channels past c_in read the row's next values: computed, never stored.
                    let b = _mm256_set1_ps(unsafe { *xr.add(c.min(nci - 1)) });
                    for v in 0..NV {
                        row[v] = _mm256_fmadd_ps(b, dv[v], row[v]);
                    }
                }
            }
            for (c, row) in acc.iter().enumerate().take(nci) {
                let dst = unsafe { g.as_mut_ptr().add((ci0 + c) * c_out + v0 * L) };
                for v in 0..NV {
                    if used[v] {
                        unsafe { _mm256_maskstore_ps(dst.add(v * L), masks[v], row[v]) };
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::engine::conv::tests::data;

    /// Three offsets over 700 inputs and 650 outputs (more than a chunk of pairs), every input
    /// and every output at most once per offset (as in the rulebooks), one offset empty.
    fn rules() -> Rulebook {
        let (n_in, n_out) = (700u32, 650u32);
        let mut inputs = vec![Vec::new(); 3];
        let mut outputs = vec![Vec::new(); 3];
        for o in 0..n_out {
            inputs[0].push((o * 3 + 5) % n_in);
            outputs[0].push(o);
            if o % 3 != 0 {
                inputs[2].push((o * 11 + 1) % n_in);
                outputs[2].push(n_out - 1 - o);
            }
        }
        Rulebook {
            n_in: n_in as usize,
            n_out: n_out as usize,
            inputs,
            outputs,
        }
    }

    /// `out[outs] += x[ins] W_k` and `dW_k` as the definitions read, in f64.
    fn naive(x: &[f32], w: &[f32], d: &[f32], c_in: usize, c_out: usize, r: &Rulebook) -> (Vec<f64>, Vec<f64>) {
        let mut out = vec![0.0f64; r.n_out * c_out];
        let mut g = vec![0.0f64; r.offsets() * c_in * c_out];
        for k in 0..r.offsets() {
            for (&i, &o) in r.inputs[k].iter().zip(&r.outputs[k]) {
                let (i, o) = (i as usize, o as usize);
                for a in 0..c_in {
                    for b in 0..c_out {
                        out[o * c_out + b] += (x[i * c_in + a] * w[(k * c_in + a) * c_out + b]) as f64;
                        g[(k * c_in + a) * c_out + b] += (x[i * c_in + a] * d[o * c_out + b]) as f64;
                    }
                }
            }
        }
        (out, g)
    }

    fn close(what: &str, got: &[f32], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{what}");
        for (j, (a, b)) in got.iter().zip(want).enumerate() {
            assert!(
                (*a as f64 - b).abs() <= 1e-3 * (1.0 + b.abs()),
                "{what} at {j}: {a} vs {b}"
            );
        }
    }

    /// Forward, input gradient (the transposed use) and weight gradient on every SIMD
    /// instruction set this CPU has, at channel counts around each tile shape and vector tail.
    #[test]
    fn every_kernel_equals_the_definition() {
        let r = rules();
        for isa in Isa::supported().into_iter().filter(|&i| i != Isa::Portable) {
            for &(c_in, c_out) in &[
                (3, 5),
                (8, 8),
                (7, 13),
                (16, 16),
                (5, 24),
                (9, 40),
                (4, 48),
                (6, 64),
                (3, 72),
            ] {
                let x = data(r.n_in * c_in, 1);
                let w = data(r.offsets() * c_in * c_out, 2);
                let d = data(r.n_out * c_out, 3);
                let (want_out, want_g) = naive(&x, &w, &d, c_in, c_out, &r);
                let mut out = vec![0.0f32; r.n_out * c_out];
                gather_gemm_scatter_on(isa, &x, &w, c_in, c_out, &r, false, &mut out);
                close(&format!("{isa:?} forward {c_in}->{c_out}"), &out, &want_out);
                let g = weight_grad_on(isa, &x, &d, c_in, c_out, &r);
                close(&format!("{isa:?} weight gradient {c_in}->{c_out}"), &g, &want_g);
                // Input gradient: dx[ins] += dout[outs] W_k^T.
                let mut dx = vec![0.0f32; r.n_in * c_in];
                gather_gemm_scatter_on(isa, &d, &w, c_out, c_in, &r, true, &mut dx);
                let mut want_dx = vec![0.0f64; r.n_in * c_in];
                for k in 0..r.offsets() {
                    for (&i, &o) in r.inputs[k].iter().zip(&r.outputs[k]) {
                        for a in 0..c_in {
                            for b in 0..c_out {
                                want_dx[i as usize * c_in + a] +=
                                    (d[o as usize * c_out + b] * w[(k * c_in + a) * c_out + b]) as f64;
                            }
                        }
                    }
                }
                close(&format!("{isa:?} input gradient {c_in}->{c_out}"), &dx, &want_dx);
            }
        }
    }
}
