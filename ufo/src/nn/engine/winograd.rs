//! Winograd's minimal filtering F(2x2, 3x3) for the dense passes that are a 3x3 stride-1,
//! dilation-1 correlation (the forward of such a convolution, and its input gradient, the
//! flipped kernel over the output gradient): each 2x2 block of output pixels ("tile") costs
//! 16 multiply-adds per input and output channel instead of the direct kernel's 36 (Lavin and
//! Gray, "Fast Algorithms for Convolutional Neural Networks", 2016). Used by [`Pass::run`] and
//! [`Pass::weight_grad`] on CPUs whose fastest kernels are the AVX2 ones, where the direct tile
//! reaches half the FMA peak or less; with AVX-512 the direct kernels stay
//! (`UFO_ENGINE_WINOGRAD=0` turns it off anywhere, to compare).
//!
//! Written by hand for the same reason as [`super::conv`]: no crate runs it on this layout.
//!
//! # Per work item (one image, two rows of tiles: four output rows)
//! 1. Input transform `V = B^T d B` of every tile's 4x4 source patch, per input channel, 8
//!    tiles a vector: the four source rows are deinterleaved into even and odd columns, so that
//!    the patch columns of 8 consecutive tiles are 4 plain vector loads.
//! 2. For each of the 16 transformed positions `xi`, a product `M[xi] = U[xi] V[xi]` over the
//!    input channels: a register tile of 6 output channels x 16 tiles, like the direct one.
//! 3. Output transform `Y = A^T M A`, the epilogue (scale, shift, ReLU), the even and odd
//!    output columns interleaved back and stored; the moments of the stored values per row.
//!
//! The weights' transform `U = G g G^T` is computed per call (`16 c_out c_in` values). The
//! weight gradient is `G^T dU G` with `dU[xi] = sum over tiles of (A dY A^T)[xi] V[xi]`: the
//! same input transform, the output gradient's transform, products summed over the tiles of a
//! band of rows into accumulators, the bands' sums added in order.
//! Sums run in a fixed order whatever the thread count: the results are the same bits on 1
//! and 2 threads. They differ from the direct kernel's by rounding (the transforms add and
//! subtract before the products): the tests bound the difference.
#![allow(unsafe_code)]

use rayon::prelude::*;

use super::conv::{Epilogue, Moments, Out, Pass, for_items};
use super::plane::Plane;

/// Output channels of the product's register tile.
const CB: usize = 6;
/// Tiles of the product's register tile (two AVX2 vectors of 8 lanes).
const TB: usize = 16;
/// Tile rows of a work item: they share the transforms of their common source rows.
const TR: usize = 2;
/// The kernel transform of F(2x2, 3x3): `U = G g G^T`.
const G: [[f32; 3]; 4] = [[1.0, 0.0, 0.0], [0.5, 0.5, 0.5], [0.5, -0.5, 0.5], [0.0, 0.0, 1.0]];

/// Whether [`Pass::run`] may use this path: not when `UFO_ENGINE_WINOGRAD` is `0` or `off`.
pub fn enabled() -> bool {
    use std::sync::OnceLock;
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| !matches!(std::env::var("UFO_ENGINE_WINOGRAD").as_deref(), Ok("0") | Ok("off")))
}

/// The top-left tap `(row, col)` of a pass that is a 3x3 stride-1 correlation (nine taps on a
/// unit grid, in any order), or `None`.
pub fn origin(pass: &Pass) -> Option<(usize, usize)> {
    if pass.row_step != 1 || pass.taps.len() != 9 {
        return None;
    }
    let r0 = pass.taps.iter().map(|t| t.row).min()?;
    let c0 = pass.taps.iter().map(|t| t.col).min()?;
    let mut seen = [false; 9];
    for t in pass.taps {
        let (dy, dx) = (t.row - r0, t.col - c0);
        if dy > 2 || dx > 2 || seen[dy * 3 + dx] {
            return None;
        }
        seen[dy * 3 + dx] = true;
    }
    Some((r0, c0))
}

/// `U[xi][blk][ci][j] = (G g G^T)[xi]` for output channel `blk * CB + j` (zero beyond
/// `c_out`), `g` the 3x3 kernel of `(co, ci)` by position relative to `origin`.
fn transform_weights(pass: &Pass, origin: (usize, usize)) -> Vec<f32> {
    let w = pass.weights;
    let (c_out, c_in) = (w.c_out, w.c_in);
    let blocks = c_out.div_ceil(CB);
    // Tap index of each kernel position.
    let mut at = [0usize; 9];
    for (t, tap) in pass.taps.iter().enumerate() {
        at[(tap.row - origin.0) * 3 + (tap.col - origin.1)] = t;
    }
    let mut u = vec![0.0f32; 16 * blocks * c_in * CB];
    for co in 0..c_out {
        let (blk, j) = (co / CB, co % CB);
        for ci in 0..c_in {
            // The packed layout of `super::conv::Packed`: [blk][ci][tap][CB].
            let g = |ky: usize, kx: usize| w.data[((blk * c_in + ci) * w.taps + at[ky * 3 + kx]) * CB + j];
            // Gg: 4 x 3.
            let mut gg = [[0.0f32; 3]; 4];
            for (a, row) in gg.iter_mut().enumerate() {
                for (kx, v) in row.iter_mut().enumerate() {
                    *v = (0..3).map(|ky| G[a][ky] * g(ky, kx)).sum();
                }
            }
            for a in 0..4 {
                for b in 0..4 {
                    let v: f32 = (0..3).map(|kx| gg[a][kx] * G[b][kx]).sum();
                    u[(((a * 4 + b) * blocks + blk) * c_in + ci) * CB + j] = v;
                }
            }
        }
    }
    u
}

/// Runs an eligible pass ([`origin`]) into `out`; the CPU must have AVX2 and FMA. The same
/// contract as [`Pass::run`]: the interior of `og` written, the border untouched, the moments
/// of each channel's stored values with `stats`.
pub fn run(
    pass: &Pass,
    origin: (usize, usize),
    out: &mut [f32],
    og: Plane,
    epi: &Epilogue,
    stats: bool,
) -> Option<Vec<Moments>> {
    #[cfg(target_arch = "x86_64")]
    {
        assert!(
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
            "the Winograd kernels need AVX2 and FMA"
        );
        assert_eq!(out.len(), og.len(), "output size");
        let u = transform_weights(pass, origin);
        let ptr = Out(out.as_mut_ptr());
        let starts: Vec<usize> = (0..og.height.div_ceil(2)).step_by(TR).collect();
        for_items(og, &starts, stats, |b, tr, m| {
            let p = ptr;
            // SAFETY: item (b, tr) writes only output rows 2 tr to 2 (tr + TR) - 1 of image b;
            // the CPU has AVX2 and FMA (asserted); reads stay inside the source (rows and
            // columns past it read zeros from a copy).
            avx2::SCRATCH.with_borrow_mut(|s| unsafe { avx2::tile_rows(pass, origin, &u, b, tr, p.0, og, epi, m, s) });
        })
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (pass, origin, out, og, epi, stats);
        unreachable!("the Winograd path runs on x86_64 only")
    }
}

/// The weight gradient of an eligible pass ([`origin`]) given the output gradient `dout` in
/// `dg`: the contract of [`Pass::weight_grad`] (`[tap][co][ci]`, the pass's tap order), as
/// `G^T dU G` of the gradient of the transformed weights. The CPU must have AVX2 and FMA.
pub fn weight_grad(pass: &Pass, origin: (usize, usize), dout: &[f32], dg: Plane) -> Vec<f32> {
    #[cfg(target_arch = "x86_64")]
    {
        assert!(
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma"),
            "the Winograd kernels need AVX2 and FMA"
        );
        let sg = pass.src_plane;
        assert_eq!(pass.src.len(), sg.len(), "source size");
        assert_eq!(dout.len(), dg.len(), "output gradient size");
        assert_eq!(sg.batch, dg.batch, "batch");
        assert!(
            dg.height + 2 + origin.0 <= sg.rows() && dg.width + 2 + origin.1 <= sg.cols(),
            "the taps read outside the source {sg:?} for output {dg:?}"
        );
        let (c_out, c_in) = (dg.channels, sg.channels);
        // Chunks of at least 128 tiles (the accumulators are loaded and stored once a chunk),
        // bands of whole chunks, about 8 items in all (each sums its accumulators once).
        let tile_rows = dg.height.div_ceil(2);
        let ntp = dg.width.div_ceil(2).div_ceil(TB) * TB;
        let chunk = (128 / ntp).max(TR);
        let band = (dg.batch * tile_rows).div_ceil(8).div_ceil(chunk).max(1) * chunk;
        let items: Vec<(usize, usize)> = (0..dg.batch)
            .flat_map(|b| (0..tile_rows).step_by(band).map(move |tr| (b, tr)))
            .collect();
        let partial: Vec<Vec<f32>> = items
            .par_iter()
            // SAFETY: the CPU has AVX2 and FMA (asserted); the kernel reads the source rows
            // and columns the taps reach (asserted above) and past them zeros from a copy.
            .map(|&(b, tr)| {
                avx2::SCRATCH.with_borrow_mut(|s| unsafe {
                    avx2::weight_grad_band(pass, origin, dout, dg, b, tr, band, chunk, s)
                })
            })
            .collect();
        let mut du = vec![0.0f32; 16 * c_out * c_in];
        for p in partial {
            for (t, v) in du.iter_mut().zip(p) {
                *t += v;
            }
        }
        // dg = G^T dU G, into the pass's tap order.
        let mut at = [0usize; 9];
        for (t, tap) in pass.taps.iter().enumerate() {
            at[(tap.row - origin.0) * 3 + (tap.col - origin.1)] = t;
        }
        let mut out = vec![0.0f32; 9 * c_out * c_in];
        let pairs = c_out * c_in;
        for k in 0..pairs {
            // t = G^T dU (3 x 4), then t G (3 x 3).
            let mut t = [[0.0f32; 4]; 3];
            for (ky, row) in t.iter_mut().enumerate() {
                for (bb, x) in row.iter_mut().enumerate() {
                    *x = (0..4).map(|a| G[a][ky] * du[(a * 4 + bb) * pairs + k]).sum();
                }
            }
            for (ky, row) in t.iter().enumerate() {
                for kx in 0..3 {
                    let s: f32 = (0..4).map(|bb| row[bb] * G[bb][kx]).sum();
                    out[at[ky * 3 + kx] * pairs + k] = s;
                }
            }
        }
        out
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (pass, origin, dout, dg);
        unreachable!("the Winograd path runs on x86_64 only")
    }
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::conv::avx2::{L, hsum, lanes};
    use super::super::conv::{Epilogue, Moments, Pass};
    use super::super::plane::Plane;
    use super::{CB, TB, TR};

    thread_local! {
        /// Per-thread scratch: row segment, even/odd columns, column transforms, V, M (or the
        /// output gradient's transform), the output gradient's even/odd columns, the weight
        /// gradient's accumulators, zeros.
        pub(super) static SCRATCH: std::cell::RefCell<[Vec<f32>; 8]> = const {
            std::cell::RefCell::new([
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
                Vec::new(),
            ])
        };
    }

    /// `v` at least `n` long (its values are whatever they were: every use writes first).
    fn at_least(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
        if v.len() < n {
            v.resize(n, 0.0);
        }
        &mut v[..n]
    }

    /// Even and odd values of a row: `e[k] = s[2k]`, `o[k] = s[2k + 1]` for `k < n` (`n` a
    /// multiple of 8), `s` the `avail` values at `row` (none when `row` is `None`), zeros past
    /// them; `seg` is scratch of 16 values.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn deinterleave(row: Option<*const f32>, avail: usize, n: usize, e: *mut f32, o: *mut f32, seg: &mut [f32]) {
        unsafe {
            for k in (0..n).step_by(L) {
                let (a, c) = match row {
                    Some(p) if 2 * k + 2 * L <= avail => {
                        (_mm256_loadu_ps(p.add(2 * k)), _mm256_loadu_ps(p.add(2 * k + L)))
                    }
                    _ => {
                        // The row's end (or no row): zeros beyond it.
                        seg[..2 * L].fill(0.0);
                        if let Some(p) = row
                            && 2 * k < avail
                        {
                            let m = (avail - 2 * k).min(2 * L);
                            std::ptr::copy_nonoverlapping(p.add(2 * k), seg.as_mut_ptr(), m);
                        }
                        (_mm256_loadu_ps(seg.as_ptr()), _mm256_loadu_ps(seg.as_ptr().add(L)))
                    }
                };
                // [a0 a2 c0 c2 | a4 a6 c4 c6] -> [a0 a2 a4 a6 c0 c2 c4 c6].
                let ev = _mm256_shuffle_ps::<0b10_00_10_00>(a, c);
                let od = _mm256_shuffle_ps::<0b11_01_11_01>(a, c);
                let ev = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(ev)));
                let od = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(od)));
                _mm256_storeu_ps(e.add(k), ev);
                _mm256_storeu_ps(o.add(k), od);
            }
        }
    }

    /// `V = B^T d B` of the tiles of image `b`'s tile rows `tr0..tr0 + trn` (`ntp` tiles a
    /// row) into `v[xi][ci][tile]`, the tile rows one after the other.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn input_transform(
        pass: &Pass,
        origin: (usize, usize),
        b: usize,
        tr0: usize,
        trn: usize,
        ntp: usize,
        seg: &mut Vec<f32>,
        eo: &mut Vec<f32>,
        ct: &mut Vec<f32>,
        v: &mut [f32],
    ) {
        let sg = pass.src_plane;
        let c_in = sg.channels;
        let (rows, cols, plane) = (sg.rows(), sg.cols(), sg.plane_len());
        let tiles = trn * ntp;
        // Source rows read: 2 per tile row and 2 more.
        let nrows = 2 * trn + 2;
        // Even and odd source columns: E[k] = s[2k], O[k] = s[2k + 1] of the row segment s
        // from the origin's column; tile t reads E[t], O[t], E[t + 1], O[t + 1].
        let half = ntp + L;
        let seg = at_least(seg, 2 * L);
        let eo = at_least(eo, 2 * half);
        // The column transform (d B) of every source row: [row][j][tile].
        let ct = at_least(ct, nrows * 4 * ntp);
        let src = pass.src.as_ptr();
        let avail = cols - origin.1;
        unsafe {
            for ci in 0..c_in {
                for i in 0..nrows {
                    let r = 2 * tr0 + origin.0 + i;
                    let row = (r < rows).then(|| src.add((b * c_in + ci) * plane + r * cols + origin.1));
                    let (e, o) = (eo.as_mut_ptr(), eo.as_mut_ptr().add(half));
                    deinterleave(row, avail, half, e, o, seg);
                    let (e, o) = (eo.as_ptr(), eo.as_ptr().add(half));
                    let dst = ct.as_mut_ptr().add(i * 4 * ntp);
                    for t0 in (0..ntp).step_by(L) {
                        let e0 = _mm256_loadu_ps(e.add(t0));
                        let e1 = _mm256_loadu_ps(e.add(t0 + 1));
                        let o0 = _mm256_loadu_ps(o.add(t0));
                        let o1 = _mm256_loadu_ps(o.add(t0 + 1));
                        _mm256_storeu_ps(dst.add(t0), _mm256_sub_ps(e0, e1));
                        _mm256_storeu_ps(dst.add(ntp + t0), _mm256_add_ps(o0, e1));
                        _mm256_storeu_ps(dst.add(2 * ntp + t0), _mm256_sub_ps(e1, o0));
                        _mm256_storeu_ps(dst.add(3 * ntp + t0), _mm256_sub_ps(o0, o1));
                    }
                }
                // Row transform of each tile row q (source rows 2q..2q + 3): V[a][j] = (B^T c)[a][j].
                for q in 0..trn {
                    let c = |i: usize, j: usize, t0: usize| {
                        _mm256_loadu_ps(ct.as_ptr().add(((2 * q + i) * 4 + j) * ntp + t0))
                    };
                    for j in 0..4 {
                        for t0 in (0..ntp).step_by(L) {
                            let (c0, c1, c2, c3) = (c(0, j, t0), c(1, j, t0), c(2, j, t0), c(3, j, t0));
                            let vals = [
                                _mm256_sub_ps(c0, c2),
                                _mm256_add_ps(c1, c2),
                                _mm256_sub_ps(c2, c1),
                                _mm256_sub_ps(c1, c3),
                            ];
                            for (a, val) in vals.into_iter().enumerate() {
                                let xi = a * 4 + j;
                                _mm256_storeu_ps(v.as_mut_ptr().add((xi * c_in + ci) * tiles + q * ntp + t0), val);
                            }
                        }
                    }
                }
            }
        }
    }

    /// One item of [`super::run`]: image `b`, the tile rows `tr0..tr0 + TR` (output rows
    /// `2 tr0` to `2 tr0 + 2 TR - 1`, those that exist), in the thread's `scratch`.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tile_rows(
        pass: &Pass,
        origin: (usize, usize),
        u: &[f32],
        b: usize,
        tr0: usize,
        out: *mut f32,
        og: Plane,
        epi: &Epilogue,
        m: &mut [Moments],
        scratch: &mut [Vec<f32>; 8],
    ) {
        let sg = pass.src_plane;
        let (c_in, c_out) = (sg.channels, og.channels);
        let blocks = c_out.div_ceil(CB);
        // Tile rows of this item, tiles along a row padded to whole register tiles.
        let trn = TR.min(og.height.div_ceil(2) - tr0);
        let nt = og.width.div_ceil(2);
        let ntp = nt.div_ceil(TB) * TB;
        let tiles = trn * ntp;
        let [seg, eo, ct, v, mm, ..] = scratch;
        // V[xi][ci][tile] and M[xi][co][tile], the item's tile rows one after the other.
        let v = at_least(v, 16 * c_in * tiles);
        let mm = at_least(mm, 16 * c_out * tiles);
        unsafe {
            // 1. Input transform.
            input_transform(pass, origin, b, tr0, trn, ntp, seg, eo, ct, v);

            // 2. The products over input channels.
            for xi in 0..16 {
                let vx = v.as_ptr().add(xi * c_in * tiles);
                for blk in 0..blocks {
                    let ub = u.as_ptr().add((xi * blocks + blk) * c_in * CB);
                    for tb in (0..tiles).step_by(TB) {
                        let mut acc = [[_mm256_setzero_ps(); 2]; CB];
                        let mut vp = vx.add(tb);
                        let mut up = ub;
                        for _ in 0..c_in {
                            let x0 = _mm256_loadu_ps(vp);
                            let x1 = _mm256_loadu_ps(vp.add(L));
                            for (j, a) in acc.iter_mut().enumerate() {
                                let w = _mm256_set1_ps(*up.add(j));
                                a[0] = _mm256_fmadd_ps(x0, w, a[0]);
                                a[1] = _mm256_fmadd_ps(x1, w, a[1]);
                            }
                            vp = vp.add(tiles);
                            up = up.add(CB);
                        }
                        for (j, a) in acc.iter().enumerate() {
                            let co = blk * CB + j;
                            if co >= c_out {
                                break;
                            }
                            let dst = mm.as_mut_ptr().add((xi * c_out + co) * tiles + tb);
                            _mm256_storeu_ps(dst, a[0]);
                            _mm256_storeu_ps(dst.add(L), a[1]);
                        }
                    }
                }
            }

            // 3. Output transform, epilogue, interleave, store; moments.
            for q in 0..trn {
                let tr = tr0 + q;
                let two = if 2 * tr + 1 < og.height { 2 } else { 1 };
                for co in 0..c_out {
                    let scale = _mm256_set1_ps(epi.scale.map_or(1.0, |s| s[co]));
                    let shift = _mm256_set1_ps(epi.shift.map_or(0.0, |s| s[co]));
                    let mp = mm.as_ptr().add(co * tiles + q * ntp);
                    let at = |xi: usize, t0: usize| mp.add(xi * c_out * tiles + t0);
                    for t0 in (0..nt).step_by(L) {
                        let mut qv = [_mm256_setzero_ps(); 16];
                        for (xi, x) in qv.iter_mut().enumerate() {
                            *x = _mm256_loadu_ps(at(xi, t0));
                        }
                        // Rows: s0j = m0j + m1j + m2j, s1j = m1j - m2j - m3j.
                        let mut s = [[_mm256_setzero_ps(); 4]; 2];
                        for j in 0..4 {
                            s[0][j] = _mm256_add_ps(_mm256_add_ps(qv[j], qv[4 + j]), qv[8 + j]);
                            s[1][j] = _mm256_sub_ps(_mm256_sub_ps(qv[4 + j], qv[8 + j]), qv[12 + j]);
                        }
                        for (a, sa) in s.iter().enumerate().take(two) {
                            let mut y0 = _mm256_add_ps(_mm256_add_ps(sa[0], sa[1]), sa[2]);
                            let mut y1 = _mm256_sub_ps(_mm256_sub_ps(sa[1], sa[2]), sa[3]);
                            y0 = _mm256_fmadd_ps(y0, scale, shift);
                            y1 = _mm256_fmadd_ps(y1, scale, shift);
                            if epi.relu {
                                y0 = _mm256_max_ps(y0, _mm256_setzero_ps());
                                y1 = _mm256_max_ps(y1, _mm256_setzero_ps());
                            }
                            // [y0_0 y1_0 y0_1 y1_1 | y0_4 y1_4 y0_5 y1_5] and the upper pairs.
                            let lo = _mm256_unpacklo_ps(y0, y1);
                            let hi = _mm256_unpackhi_ps(y0, y1);
                            let first = _mm256_permute2f128_ps::<0x20>(lo, hi);
                            let second = _mm256_permute2f128_ps::<0x31>(lo, hi);
                            let x = 2 * t0;
                            let dst = out.add(og.at(b, co, 2 * tr + a, x));
                            for (k, val) in [first, second].into_iter().enumerate() {
                                let x0 = x + k * L;
                                if x0 >= og.width {
                                    break;
                                }
                                if x0 + L <= og.width {
                                    _mm256_storeu_ps(dst.add(k * L), val);
                                } else {
                                    _mm256_maskstore_ps(dst.add(k * L), lanes(og.width - x0), val);
                                }
                            }
                        }
                    }
                    if !m.is_empty() {
                        for a in 0..two {
                            let row = out.add(og.at(b, co, 2 * tr + a, 0));
                            m[co].merge(row_moments(row, og.width));
                        }
                    }
                }
            }
        }
    }

    /// The weight gradient's share of image `b`'s tile rows `tr0..tr0 + band`, transformed
    /// `chunk` tile rows at a time:
    /// `dU[xi][co][ci] = sum over tiles of (A dY A^T)[xi][co] V[xi][ci]`.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn weight_grad_band(
        pass: &Pass,
        origin: (usize, usize),
        dout: &[f32],
        dg: Plane,
        b: usize,
        tr0: usize,
        band: usize,
        chunk: usize,
        scratch: &mut [Vec<f32>; 8],
    ) -> Vec<f32> {
        // The register tile: 2 output x 6 input channels, a vector of 8 tiles each.
        const CO: usize = 2;
        const CI: usize = 6;
        let c_in = pass.src_plane.channels;
        let c_out = dg.channels;
        let (cob, cib) = (c_out.div_ceil(CO), c_in.div_ceil(CI));
        let nt = dg.width.div_ceil(2);
        let ntp = nt.div_ceil(TB) * TB;
        let end = (tr0 + band).min(dg.height.div_ceil(2));
        let half = ntp + L;
        let [seg, eo, ct, v, z, ye, acc, zeros] = scratch;
        let acc = at_least(acc, 16 * cob * cib * CO * CI * L);
        acc.fill(0.0);
        let zeros = at_least(zeros, chunk * ntp);
        zeros.fill(0.0);
        // Even and odd columns of the two output-gradient rows of a tile row.
        let ye = at_least(ye, 4 * half);
        let zero = _mm256_setzero_ps();
        unsafe {
            let mut q0 = tr0;
            while q0 < end {
                let trn = chunk.min(end - q0);
                let tiles = trn * ntp;
                let v = at_least(v, 16 * c_in * tiles);
                input_transform(pass, origin, b, q0, trn, ntp, seg, eo, ct, v);
                // Z = A dY A^T per tile: [xi][co][tile]; rows and columns past the output are 0.
                let z = at_least(z, 16 * c_out * tiles);
                for co in 0..c_out {
                    for q in 0..trn {
                        for a in 0..2 {
                            let y = 2 * (q0 + q) + a;
                            let row = (y < dg.height).then(|| dout.as_ptr().add(dg.at(b, co, y, 0)));
                            let e = ye.as_mut_ptr().add(a * 2 * half);
                            deinterleave(row, dg.width, ntp, e, e.add(half), seg);
                        }
                        let yp = ye.as_ptr();
                        for t0 in (0..ntp).step_by(L) {
                            let y00 = _mm256_loadu_ps(yp.add(t0));
                            let y01 = _mm256_loadu_ps(yp.add(half + t0));
                            let y10 = _mm256_loadu_ps(yp.add(2 * half + t0));
                            let y11 = _mm256_loadu_ps(yp.add(3 * half + t0));
                            // Columns: w[a] = (y A^T)[a]; then rows: Z = A w.
                            let w = [
                                [
                                    y00,
                                    _mm256_add_ps(y00, y01),
                                    _mm256_sub_ps(y00, y01),
                                    _mm256_sub_ps(zero, y01),
                                ],
                                [
                                    y10,
                                    _mm256_add_ps(y10, y11),
                                    _mm256_sub_ps(y10, y11),
                                    _mm256_sub_ps(zero, y11),
                                ],
                            ];
                            for (j, (&w0, &w1)) in w[0].iter().zip(&w[1]).enumerate() {
                                let zs = [
                                    w0,
                                    _mm256_add_ps(w0, w1),
                                    _mm256_sub_ps(w0, w1),
                                    _mm256_sub_ps(zero, w1),
                                ];
                                for (i, val) in zs.into_iter().enumerate() {
                                    let xi = i * 4 + j;
                                    _mm256_storeu_ps(z.as_mut_ptr().add((xi * c_out + co) * tiles + q * ntp + t0), val);
                                }
                            }
                        }
                    }
                }
                // The products, summed over this chunk's tiles into the accumulators.
                for xi in 0..16 {
                    for cb in 0..cob {
                        let d: [*const f32; CO] = std::array::from_fn(|j| {
                            if cb * CO + j < c_out {
                                z.as_ptr().add((xi * c_out + cb * CO + j) * tiles)
                            } else {
                                zeros.as_ptr()
                            }
                        });
                        for ib in 0..cib {
                            let s: [*const f32; CI] = std::array::from_fn(|i| {
                                if ib * CI + i < c_in {
                                    v.as_ptr().add((xi * c_in + ib * CI + i) * tiles)
                                } else {
                                    zeros.as_ptr()
                                }
                            });
                            let ap = acc.as_mut_ptr().add(((xi * cob + cb) * cib + ib) * CO * CI * L);
                            let mut a = [[zero; CI]; CO];
                            for (j, row) in a.iter_mut().enumerate() {
                                for (i, x) in row.iter_mut().enumerate() {
                                    *x = _mm256_loadu_ps(ap.add((j * CI + i) * L));
                                }
                            }
                            for t in (0..tiles).step_by(L) {
                                let dv: [__m256; CO] = std::array::from_fn(|j| _mm256_loadu_ps(d[j].add(t)));
                                for i in 0..CI {
                                    let sv = _mm256_loadu_ps(s[i].add(t));
                                    for j in 0..CO {
                                        a[j][i] = _mm256_fmadd_ps(dv[j], sv, a[j][i]);
                                    }
                                }
                            }
                            for (j, row) in a.iter().enumerate() {
                                for (i, x) in row.iter().enumerate() {
                                    _mm256_storeu_ps(ap.add((j * CI + i) * L), *x);
                                }
                            }
                        }
                    }
                }
                q0 += trn;
            }
            let mut du = vec![0.0f32; 16 * c_out * c_in];
            for xi in 0..16 {
                for cb in 0..cob {
                    for ib in 0..cib {
                        let ap = acc.as_ptr().add(((xi * cob + cb) * cib + ib) * CO * CI * L);
                        for j in 0..CO.min(c_out - cb * CO) {
                            for i in 0..CI.min(c_in - ib * CI) {
                                let (co, ci) = (cb * CO + j, ib * CI + i);
                                du[(xi * c_out + co) * c_in + ci] = hsum(_mm256_loadu_ps(ap.add((j * CI + i) * L)));
                            }
                        }
                    }
                }
            }
            du
        }
    }

    /// The moments of `n` values at `p` (two passes: the mean, then the squared deviations).
    #[target_feature(enable = "avx2,fma")]
    unsafe fn row_moments(p: *const f32, n: usize) -> Moments {
        unsafe {
            let load = |x: usize| {
                if x + L <= n {
                    _mm256_loadu_ps(p.add(x))
                } else {
                    _mm256_maskload_ps(p.add(x), lanes(n - x))
                }
            };
            let mut sum = _mm256_setzero_ps();
            for x in (0..n).step_by(L) {
                sum = _mm256_add_ps(sum, load(x));
            }
            let mean = hsum(sum) / n as f32;
            let mv = _mm256_set1_ps(mean);
            let mut m2 = _mm256_setzero_ps();
            for x in (0..n).step_by(L) {
                let keep = _mm256_castsi256_ps(lanes(n - x));
                let d = _mm256_and_ps(_mm256_sub_ps(load(x), mv), keep);
                m2 = _mm256_fmadd_ps(d, d, m2);
            }
            Moments {
                n: n as f64,
                mean: mean as f64,
                m2: hsum(m2) as f64,
            }
        }
    }
}

#[cfg(all(test, target_arch = "x86_64"))]
mod tests {
    use super::super::conv::{Isa, Packed, taps_stride1, taps_stride1_transposed};
    use super::super::plane::pad;
    use super::*;

    fn data(n: usize, seed: u32) -> Vec<f32> {
        super::super::conv::tests::data(n, seed)
    }

    fn have_avx2() -> bool {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }

    /// Winograd against the portable direct loops on one pass: outputs within `1e-5` of the
    /// largest, moments close, the border untouched.
    #[allow(clippy::too_many_arguments)]
    fn compare(
        batch: usize,
        c_in: usize,
        c_out: usize,
        h: usize,
        w: usize,
        src_pad: usize,
        transposed: bool,
        relu: bool,
    ) {
        let sg = Plane::new(batch, c_in, h, w, src_pad);
        let x = pad(&data(batch * c_in * h * w, (c_in * 31 + h) as u32), sg);
        let wt = data(c_out * c_in * 9, (c_out * 7 + w) as u32);
        let (taps, order) = if transposed {
            taps_stride1_transposed(3, 1, src_pad)
        } else {
            taps_stride1(3, 1, src_pad)
        };
        let packed = if transposed {
            // The input gradient's pass: the forward's outputs are this pass's inputs.
            Packed::transposed(&wt, c_in, c_out, [3, 3], &order)
        } else {
            Packed::forward(&wt, c_out, c_in, [3, 3], &order)
        };
        let pass = Pass {
            src: &x,
            src_plane: sg,
            row_step: 1,
            taps: &taps,
            weights: &packed,
        };
        let o = origin(&pass).expect("a 3x3 stride-1 pass is eligible");
        let og = Plane::new(batch, c_out, h, w, 1);
        let scale: Vec<f32> = (0..c_out).map(|c| 0.5 + c as f32 * 0.1).collect();
        let shift: Vec<f32> = (0..c_out).map(|c| c as f32 * 0.05 - 0.3).collect();
        let epi = Epilogue {
            scale: Some(&scale),
            shift: Some(&shift),
            relu,
        };
        let mut direct = vec![7.0f32; og.len()];
        let md = pass
            .run_on(Isa::Portable, &mut direct, og, &epi, true)
            .expect("moments");
        let mut fast = vec![7.0f32; og.len()];
        let mf = run(&pass, o, &mut fast, og, &epi, true).expect("moments");
        let top = direct.iter().fold(0.0f32, |a, v| a.max(v.abs()));
        for (i, (a, b)) in direct.iter().zip(&fast).enumerate() {
            assert!(
                (a - b).abs() <= 1e-5 * top.max(1.0),
                "{batch}x{c_in}->{c_out} {h}x{w} pad {src_pad}: value {i}: {a} direct, {b} Winograd"
            );
        }
        for (a, b) in md.iter().zip(&mf) {
            assert_eq!(a.n, b.n);
            assert!((a.mean - b.mean).abs() <= 1e-4 * top.max(1.0) as f64, "{a:?} {b:?}");
            assert!((a.m2 - b.m2).abs() <= 1e-4 * a.m2.max(1.0), "{a:?} {b:?}");
        }
    }

    /// (batch, c_in, c_out, height, width, source border): odd and even sizes, widths below,
    /// at and past a register tile (16 tiles = 32 pixels), channel counts below, at and past
    /// the tiles' 6, wider source borders, several bands of the weight gradient.
    const SHAPES: &[(usize, usize, usize, usize, usize, usize)] = &[
        (1, 1, 1, 1, 1, 1),
        (2, 3, 16, 7, 5, 1),
        (1, 16, 16, 16, 16, 1),
        (2, 40, 16, 13, 33, 1),
        (1, 5, 7, 10, 31, 2),
        (1, 24, 24, 9, 64, 1),
        (2, 24, 24, 37, 64, 1),
        (2, 8, 1, 6, 47, 3),
    ];

    #[test]
    fn winograd_equals_the_direct_convolution() {
        if !have_avx2() {
            return;
        }
        for &(batch, c_in, c_out, h, w, p) in SHAPES {
            compare(batch, c_in, c_out, h, w, p, false, false);
            compare(batch, c_in, c_out, h, w, p, false, true);
            compare(batch, c_out, c_in, h, w, p, true, false);
        }
    }

    #[test]
    fn the_weight_gradient_equals_the_direct_one() {
        if !have_avx2() {
            return;
        }
        for &(batch, c_in, c_out, h, w, p) in SHAPES {
            let sg = Plane::new(batch, c_in, h, w, p);
            let x = pad(&data(batch * c_in * h * w, (c_in * 17 + h) as u32), sg);
            let dg = Plane::new(batch, c_out, h, w, 1);
            let dout = pad(&data(batch * c_out * h * w, (c_out * 5 + w) as u32), dg);
            let (taps, order) = taps_stride1(3, 1, p);
            let packed = Packed::forward(&vec![0.0; c_out * c_in * 9], c_out, c_in, [3, 3], &order);
            let pass = Pass {
                src: &x,
                src_plane: sg,
                row_step: 1,
                taps: &taps,
                weights: &packed,
            };
            let direct = pass.weight_grad_on(Isa::Portable, &dout, dg);
            let fast = weight_grad(&pass, origin(&pass).expect("eligible"), &dout, dg);
            let top = direct.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            for (i, (a, b)) in direct.iter().zip(&fast).enumerate() {
                assert!(
                    (a - b).abs() <= 2e-5 * top.max(1.0),
                    "{batch}x{c_in}->{c_out} {h}x{w} pad {p}: gradient {i}: {a} direct, {b} Winograd"
                );
            }
        }
    }

    #[test]
    fn only_unit_3x3_passes_are_eligible() {
        let packed = Packed::from_fn(1, 1, 9, |_, _, _| 1.0);
        let x = vec![0.0f32; Plane::new(1, 1, 8, 8, 2).len()];
        let check = |taps: &[super::super::conv::Tap], row_step: usize| {
            origin(&Pass {
                src: &x,
                src_plane: Plane::new(1, 1, 8, 8, 2),
                row_step,
                taps,
                weights: &packed,
            })
        };
        assert_eq!(check(&taps_stride1(3, 1, 2).0, 1), Some((1, 1)));
        assert_eq!(check(&taps_stride1_transposed(3, 1, 2).0, 1), Some((1, 1)));
        assert_eq!(check(&taps_stride1(3, 2, 2).0, 1), None, "dilation 2");
        assert_eq!(check(&taps_stride1(3, 1, 2).0, 2), None, "stride 2");
    }

    #[test]
    fn one_and_two_threads_give_the_same_bits() {
        if !have_avx2() {
            return;
        }
        let sg = Plane::new(2, 16, 20, 40, 1);
        let x = pad(&data(2 * 16 * 20 * 40, 3), sg);
        let wt = data(16 * 16 * 9, 4);
        let (taps, order) = taps_stride1(3, 1, 1);
        let packed = Packed::forward(&wt, 16, 16, [3, 3], &order);
        let pass = Pass {
            src: &x,
            src_plane: sg,
            row_step: 1,
            taps: &taps,
            weights: &packed,
        };
        let og = sg;
        let go = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            pool.install(|| {
                let mut out = vec![0.0f32; og.len()];
                let m = run(&pass, (0, 0), &mut out, og, &Epilogue::default(), true).expect("moments");
                (out, m)
            })
        };
        let (a, ma) = go(1);
        let (b, mb) = go(2);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        assert_eq!(ma, mb);
    }
}
