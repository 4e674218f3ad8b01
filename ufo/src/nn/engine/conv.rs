//! Dense 2D convolution kernels on padded NCHW activations ([`Plane`]): forward, input
//! gradient and weight gradient, with an AVX-512 path, an AVX2 + FMA path (CPUs without
//! AVX-512, such as AMD's before Zen 4) and a portable one; [`isa`] picks one at run time.
//! Where it picks AVX2, [`Pass::run`] and [`Pass::weight_grad`] hand the 3x3 stride-1
//! correlations to Winograd's F(2x2, 3x3) ([`super::winograd`]); [`Pass::run_on`] and
//! [`Pass::weight_grad_on`] always run the direct kernels named.
//!
//! Written by hand because no Rust crate convolves at these shapes near the CPU's peak (burn's
//! flex runs the lean 2D U-Net at about 39 GFLOP/s; the `gemm` crate on im2col patches reached
//! 45-64 GFLOP/s a core at 24-56 channels; this direct kernel 140-150).
//!
//! # The tile
//! Every pass is a list of taps over a padded source: output pixel (r, x) of an image adds
//! `source[ci][r * row_step + tap.row][tap.col + x] * weight[co][ci][tap]` over input channels
//! and taps. A register tile holds [`CB`] output channels x `NV` vectors of 16 pixels along a
//! row; per input channel and tap it loads `NV` vectors of the source and broadcasts `CB`
//! weights: `CB * NV` FMAs for `NV + CB` loads. Convolutions of any stride, dilation and
//! kernel map onto taps: stride 2 reads a deinterleaved source ([`super::plane::deinterleave`]);
//! the input gradient of a stride-1 convolution is a convolution of the output gradient with
//! the flipped kernel; that of a stride-2 convolution splits into four parity classes.
//!
//! Sums run in a fixed order whatever the thread count: results are bit-identical on 1 and 2
//! threads (per-channel moments and weight gradients are merged in item order). The AVX2 tile
//! sums each output pixel in the same order, with the same fused multiply-adds, as the
//! AVX-512 one, so forward values agree bit for bit between the two; horizontal sums (the
//! moments, the weight gradients) run over 8 lanes instead of 16 and differ in rounding.
#![allow(unsafe_code)]

use rayon::prelude::*;

use super::plane::Plane;

/// Output channels of a register tile.
pub const CB: usize = 6;
/// f32 lanes of a vector.
pub const LANES: usize = 16;
/// Vectors of a register tile along a row (64 pixels).
pub const NV: usize = 4;
/// Most taps of a pass (a 3x3 kernel).
pub const MAX_TAPS: usize = 9;

/// One tap of a pass: the source row is `out_row * row_step + row`, the source column
/// `out_col + col`, both in the padded (possibly deinterleaved) source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Tap {
    pub row: usize,
    pub col: usize,
}

/// Weights packed for the tiles: `[c_out.div_ceil(CB)][c_in][taps][CB]`, zero beyond `c_out`.
#[derive(Clone, Debug, PartialEq)]
pub struct Packed {
    pub data: Vec<f32>,
    pub c_in: usize,
    pub c_out: usize,
    pub taps: usize,
}

impl Packed {
    /// Packs weights `w(co, ci, t)` of `c_out` x `c_in` x `taps`.
    pub fn from_fn(c_out: usize, c_in: usize, taps: usize, w: impl Fn(usize, usize, usize) -> f32) -> Packed {
        let blocks = c_out.div_ceil(CB);
        let mut data = vec![0.0f32; blocks * c_in * taps * CB];
        for co in 0..c_out {
            let (blk, j) = (co / CB, co % CB);
            for ci in 0..c_in {
                for t in 0..taps {
                    data[((blk * c_in + ci) * taps + t) * CB + j] = w(co, ci, t);
                }
            }
        }
        Packed {
            data,
            c_in,
            c_out,
            taps,
        }
    }

    /// A convolution's weights in burn's layout `[c_out][c_in][kh][kw]`, taps in the order of
    /// `order` (kernel positions `(ky, kx)`).
    pub fn forward(w: &[f32], c_out: usize, c_in: usize, k: [usize; 2], order: &[(usize, usize)]) -> Packed {
        assert_eq!(w.len(), c_out * c_in * k[0] * k[1], "weights [c_out, c_in, kh, kw]");
        Packed::from_fn(c_out, c_in, order.len(), |co, ci, t| {
            let (ky, kx) = order[t];
            w[((co * c_in + ci) * k[0] + ky) * k[1] + kx]
        })
    }

    /// The same weights for the input gradient: output channels are the forward's inputs.
    pub fn transposed(w: &[f32], c_out: usize, c_in: usize, k: [usize; 2], order: &[(usize, usize)]) -> Packed {
        assert_eq!(w.len(), c_out * c_in * k[0] * k[1], "weights [c_out, c_in, kh, kw]");
        Packed::from_fn(c_in, c_out, order.len(), |ci, co, t| {
            let (ky, kx) = order[t];
            w[((co * c_in + ci) * k[0] + ky) * k[1] + kx]
        })
    }

    fn block(&self, blk: usize) -> &[f32] {
        let n = self.c_in * self.taps * CB;
        &self.data[blk * n..(blk + 1) * n]
    }
}

/// What a pass does with each output value `v` of channel `co`: `v * scale[co] + shift[co]`
/// (each optional), then `max(0, .)` with `relu`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Epilogue<'a> {
    pub scale: Option<&'a [f32]>,
    pub shift: Option<&'a [f32]>,
    pub relu: bool,
}

/// Count, mean and sum of squared deviations of a channel's values (Chan et al.'s parallel
/// form), merged in a fixed order.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Moments {
    pub n: f64,
    pub mean: f64,
    pub m2: f64,
}

impl Moments {
    pub fn merge(&mut self, o: Moments) {
        if o.n == 0.0 {
            return;
        }
        if self.n == 0.0 {
            *self = o;
            return;
        }
        let n = self.n + o.n;
        let delta = o.mean - self.mean;
        self.mean += delta * o.n / n;
        self.m2 += o.m2 + delta * delta * self.n * o.n / n;
        self.n = n;
    }

    /// Moments of `values`.
    pub fn of(values: &[f32]) -> Moments {
        if values.is_empty() {
            return Moments::default();
        }
        let n = values.len() as f64;
        let mean = values.iter().map(|&v| v as f64).sum::<f64>() / n;
        let m2 = values.iter().map(|&v| (v as f64 - mean).powi(2)).sum();
        Moments { n, mean, m2 }
    }

    /// The biased variance (what batch normalisation divides by).
    pub fn variance(&self) -> f64 {
        if self.n > 0.0 { self.m2 / self.n } else { 0.0 }
    }
}

/// A pass of taps over a padded source into the interior of `out_plane`.
#[derive(Clone, Copy, Debug)]
pub struct Pass<'a> {
    pub src: &'a [f32],
    /// Geometry of the source (its `cols()` is the row length, also when deinterleaved).
    pub src_plane: Plane,
    /// Source rows per output row: the stride.
    pub row_step: usize,
    pub taps: &'a [Tap],
    pub weights: &'a Packed,
}

/// A raw pointer that may cross threads: every work item writes its own rows.
#[derive(Clone, Copy)]
pub(crate) struct Out(pub(crate) *mut f32);
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

/// Runs `item(b, start, moments)` for every image `b` of `og` and every row `start` of
/// `starts`, in parallel; with `stats`, each item's per-channel moments are merged in item
/// order (so the same bits on any thread count).
pub(crate) fn for_items(
    og: Plane,
    starts: &[usize],
    stats: bool,
    item: impl Fn(usize, usize, &mut [Moments]) + Sync,
) -> Option<Vec<Moments>> {
    let items: Vec<(usize, usize)> = (0..og.batch)
        .flat_map(|b| starts.iter().map(move |&r| (b, r)))
        .collect();
    let per_item: Vec<Vec<Moments>> = items
        .par_iter()
        .map(|&(b, r)| {
            let mut m = if stats {
                vec![Moments::default(); og.channels]
            } else {
                Vec::new()
            };
            item(b, r, &mut m);
            m
        })
        .collect();
    stats.then(|| {
        let mut total = vec![Moments::default(); og.channels];
        for m in per_item {
            for (t, v) in total.iter_mut().zip(m) {
                t.merge(v);
            }
        }
        total
    })
}

/// The instruction set the engine's kernels (dense here, sparse in `nn::sparse_kernel`) run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// 16-lane vectors, 32 registers, masked loads and stores.
    Avx512,
    /// 8-lane vectors with fused multiply-add, 16 registers.
    Avx2,
    /// Plain loops, any CPU: the reference.
    Portable,
}

impl Isa {
    /// Every instruction set this CPU runs, fastest first, the portable one last.
    pub fn supported() -> Vec<Isa> {
        let mut all = Vec::new();
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                all.push(Isa::Avx512);
            }
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                all.push(Isa::Avx2);
            }
        }
        all.push(Isa::Portable);
        all
    }
}

/// The kernels that run: the fastest this CPU has, unless the environment says otherwise:
/// `UFO_ENGINE_ISA=avx2` or `portable` caps the choice (an unknown value is ignored, with a
/// warning), and `UFO_ENGINE_PORTABLE` (any value) forces the portable loops.
pub fn isa() -> Isa {
    use std::sync::OnceLock;
    static ON: OnceLock<Isa> = OnceLock::new();
    *ON.get_or_init(|| {
        let supported = Isa::supported();
        let cap = if std::env::var_os("UFO_ENGINE_PORTABLE").is_some() {
            Isa::Portable
        } else {
            match std::env::var("UFO_ENGINE_ISA").as_deref() {
                Err(_) | Ok("") | Ok("avx512") => Isa::Avx512,
                Ok("avx2") => Isa::Avx2,
                Ok("portable") => Isa::Portable,
                Ok(other) => {
                    eprintln!("warning: UFO_ENGINE_ISA={other:?} is not avx512, avx2 or portable; ignored");
                    Isa::Avx512
                }
            }
        };
        let rank = |i: Isa| match i {
            Isa::Avx512 => 0,
            Isa::Avx2 => 1,
            Isa::Portable => 2,
        };
        supported
            .into_iter()
            .find(|&i| rank(i) >= rank(cap))
            .unwrap_or(Isa::Portable)
    })
}

impl Pass<'_> {
    fn check(&self, og: Plane) {
        let (sg, w) = (self.src_plane, self.weights);
        assert_eq!(self.src.len(), sg.len(), "source size");
        assert_eq!(sg.batch, og.batch, "batch");
        assert_eq!(sg.channels, w.c_in, "source channels vs weights");
        assert_eq!(og.channels, w.c_out, "output channels vs weights");
        assert_eq!(self.taps.len(), w.taps, "taps vs weights");
        assert!(
            !self.taps.is_empty() && self.taps.len() <= MAX_TAPS,
            "1 to {MAX_TAPS} taps"
        );
        for t in self.taps {
            assert!(
                (og.height - 1) * self.row_step + t.row < sg.rows() && og.width - 1 + t.col < sg.cols(),
                "tap {t:?} reads outside the source {sg:?} for output {og:?}"
            );
        }
    }

    /// Runs the pass into `out` (geometry `og`, border left untouched); with `stats`, returns
    /// the moments of each output channel's values after the epilogue. A 3x3 stride-1
    /// correlation runs as Winograd's F(2x2, 3x3) ([`super::winograd`]) where
    /// the fastest kernels are the AVX2 ones.
    pub fn run(&self, out: &mut [f32], og: Plane, epi: &Epilogue, stats: bool) -> Option<Vec<Moments>> {
        if isa() == Isa::Avx2
            && super::winograd::enabled()
            && let Some(origin) = super::winograd::origin(self)
        {
            self.check(og);
            if let Some(s) = epi.scale {
                assert_eq!(s.len(), og.channels);
            }
            if let Some(s) = epi.shift {
                assert_eq!(s.len(), og.channels);
            }
            return super::winograd::run(self, origin, out, og, epi, stats);
        }
        self.run_on(isa(), out, og, epi, stats)
    }

    /// [`Pass::run`] on the kernels of `isa` (one of [`Isa::supported`]).
    pub fn run_on(&self, isa: Isa, out: &mut [f32], og: Plane, epi: &Epilogue, stats: bool) -> Option<Vec<Moments>> {
        assert!(Isa::supported().contains(&isa), "{isa:?} kernels on a CPU without them");
        self.check(og);
        assert_eq!(out.len(), og.len(), "output size");
        if let Some(s) = epi.scale {
            assert_eq!(s.len(), og.channels);
        }
        if let Some(s) = epi.shift {
            assert_eq!(s.len(), og.channels);
        }
        let ptr = Out(out.as_mut_ptr());
        let rows: Vec<usize> = (0..og.height).collect();
        for_items(og, &rows, stats, |b, r, m| {
            let p = ptr;
            // SAFETY: item (b, r) writes only row r of the planes of image b of `out`; the
            // CPU has the instructions of `isa` (asserted).
            unsafe {
                match isa {
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx512 => avx512::row(self, b, r, p.0, og, epi, m),
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx2 => avx2::row(self, b, r, p.0, og, epi, m),
                    _ => portable_row(self, b, r, p.0, og, epi, m),
                }
            }
        })
    }

    /// The weight gradient: `dW[t][co][ci] = sum over images and output pixels of
    /// dout[co](r, x) * source[ci][r * row_step + tap.row][tap.col + x]`, `dout` in `dg`.
    /// A 3x3 stride-1 correlation's runs as Winograd's ([`super::winograd::weight_grad`])
    /// where the fastest kernels are the AVX2 ones.
    pub fn weight_grad(&self, dout: &[f32], dg: Plane) -> Vec<f32> {
        if isa() == Isa::Avx2
            && super::winograd::enabled()
            && let Some(origin) = super::winograd::origin(self)
        {
            return super::winograd::weight_grad(self, origin, dout, dg);
        }
        self.weight_grad_on(isa(), dout, dg)
    }

    /// [`Pass::weight_grad`] on the kernels of `isa` (one of [`Isa::supported`]).
    pub fn weight_grad_on(&self, isa: Isa, dout: &[f32], dg: Plane) -> Vec<f32> {
        assert!(Isa::supported().contains(&isa), "{isa:?} kernels on a CPU without them");
        let (sg, taps) = (self.src_plane, self.taps);
        assert_eq!(self.src.len(), sg.len(), "source size");
        assert_eq!(dout.len(), dg.len(), "output gradient size");
        let (c_out, c_in) = (dg.channels, sg.channels);
        for t in taps {
            assert!(
                (dg.height - 1) * self.row_step + t.row < sg.rows() && dg.width - 1 + t.col < sg.cols(),
                "tap {t:?} outside the source"
            );
        }
        let band = (dg.batch * dg.height).div_ceil(32).max(8).min(dg.height);
        let items: Vec<(usize, usize)> = (0..dg.batch)
            .flat_map(|b| (0..dg.height.div_ceil(band)).map(move |k| (b, k * band)))
            .collect();
        let partial: Vec<Vec<f32>> = items
            .par_iter()
            .map(|&(b, r0)| {
                let rows = r0..(r0 + band).min(dg.height);
                let mut g = vec![0.0f32; taps.len() * c_out * c_in];
                // SAFETY: the slices hold the rows read (sizes and taps asserted above); the
                // CPU has the instructions of `isa` (asserted).
                match isa {
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx512 => unsafe { avx512::weight_grad_band(self, dout, dg, b, rows, &mut g) },
                    #[cfg(target_arch = "x86_64")]
                    Isa::Avx2 => unsafe { avx2::weight_grad_band(self, dout, dg, b, rows, &mut g) },
                    _ => portable_weight_grad_band(self, dout, dg, b, rows, &mut g),
                }
                g
            })
            .collect();
        let mut total = vec![0.0f32; taps.len() * c_out * c_in];
        for p in partial {
            for (t, v) in total.iter_mut().zip(p) {
                *t += v;
            }
        }
        total
    }
}

/// The reference path: plain loops, any CPU.
unsafe fn portable_row(pass: &Pass, b: usize, r: usize, out: *mut f32, og: Plane, epi: &Epilogue, m: &mut [Moments]) {
    let sg = pass.src_plane;
    let (cols, plane) = (sg.cols(), sg.plane_len());
    let img = b * sg.channels * plane;
    let mut acc = vec![0.0f32; og.width];
    for co in 0..og.channels {
        acc.fill(0.0);
        let blk = pass.weights.block(co / CB);
        for ci in 0..sg.channels {
            for (t, tap) in pass.taps.iter().enumerate() {
                let w = blk[(ci * pass.taps.len() + t) * CB + co % CB];
                let row = img + ci * plane + (r * pass.row_step + tap.row) * cols + tap.col;
                for (a, s) in acc.iter_mut().zip(&pass.src[row..row + og.width]) {
                    *a += s * w;
                }
            }
        }
        let dst = og.at(b, co, r, 0);
        for (x, a) in acc.iter_mut().enumerate() {
            let v = finish(*a, co, epi);
            *a = v;
            // SAFETY: interior of row r of plane (b, co), written by this item only.
            unsafe { *out.add(dst + x) = v };
        }
        if !m.is_empty() {
            m[co].merge(Moments::of(&acc));
        }
    }
}

#[inline(always)]
fn finish(v: f32, co: usize, epi: &Epilogue) -> f32 {
    let mut v = v;
    if let Some(s) = epi.scale {
        v *= s[co];
    }
    if let Some(s) = epi.shift {
        v += s[co];
    }
    if epi.relu { v.max(0.0) } else { v }
}

fn portable_weight_grad_band(
    pass: &Pass,
    dout: &[f32],
    dg: Plane,
    b: usize,
    rows: std::ops::Range<usize>,
    g: &mut [f32],
) {
    let sg = pass.src_plane;
    let (cols, plane) = (sg.cols(), sg.plane_len());
    let (c_out, c_in) = (dg.channels, sg.channels);
    for (t, tap) in pass.taps.iter().enumerate() {
        for co in 0..c_out {
            for ci in 0..c_in {
                let mut s = 0.0f32;
                for r in rows.clone() {
                    let d = &dout[dg.at(b, co, r, 0)..dg.at(b, co, r, 0) + dg.width];
                    let src = (b * c_in + ci) * plane + (r * pass.row_step + tap.row) * cols + tap.col;
                    for (a, x) in d.iter().zip(&pass.src[src..src + dg.width]) {
                        s += a * x;
                    }
                }
                g[(t * c_out + co) * c_in + ci] += s;
            }
        }
    }
}

/// The first `valid` lanes of a 16-lane vector (all of them from 16 on): the mask of a run's
/// last, partial vector, for the engine's and the sparse kernels' AVX-512 loads and stores.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
pub(crate) fn mask(valid: usize) -> std::arch::x86_64::__mmask16 {
    if valid >= LANES {
        0xffff
    } else {
        ((1u32 << valid) - 1) as std::arch::x86_64::__mmask16
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)] // index loops over register arrays unroll to straight-line FMAs
mod avx512 {
    use std::arch::x86_64::*;

    use super::*;

    /// One register tile: `N` vectors of CB channels from the taps' sources; with `MASKED`
    /// the last vector of each tap loads only the lanes inside its source row.
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn tile<const N: usize, const MASKED: bool, const T: usize>(
        srcs: &[*const f32; MAX_TAPS],
        masks: &[__mmask16; MAX_TAPS],
        cstride: usize,
        c_in: usize,
        w: *const f32,
    ) -> [[__m512; N]; CB] {
        let srcs: [*const f32; T] = std::array::from_fn(|t| srcs[t]);
        let mut acc = [[_mm512_setzero_ps(); N]; CB];
        unsafe {
            let mut wt = w;
            for ci in 0..c_in {
                let off = ci * cstride;
                for t in 0..T {
                    let p = srcs[t].add(off);
                    let mut xv = [_mm512_setzero_ps(); N];
                    for v in 0..N {
                        xv[v] = if MASKED && v + 1 == N {
                            _mm512_maskz_loadu_ps(masks[t], p.add(LANES * v))
                        } else {
                            _mm512_loadu_ps(p.add(LANES * v))
                        };
                    }
                    for j in 0..CB {
                        let wj = _mm512_set1_ps(*wt.add(j));
                        for v in 0..N {
                            acc[j][v] = _mm512_fmadd_ps(xv[v], wj, acc[j][v]);
                        }
                    }
                    wt = wt.add(CB);
                }
            }
        }
        acc
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn row(
        pass: &Pass,
        b: usize,
        r: usize,
        out: *mut f32,
        og: Plane,
        epi: &Epilogue,
        m: &mut [Moments],
    ) {
        let sg = pass.src_plane;
        let (cols, plane) = (sg.cols(), sg.plane_len());
        let ntaps = pass.taps.len();
        let base = unsafe { pass.src.as_ptr().add(b * sg.channels * plane) };
        let mut x0 = 0;
        while x0 < og.width {
            let nv = (og.width - x0).div_ceil(LANES).min(NV);
            let last = og.width.min(x0 + nv * LANES) - (x0 + (nv - 1) * LANES);
            let mut srcs = [std::ptr::null(); MAX_TAPS];
            let mut masks = [0xffffu16; MAX_TAPS];
            for (t, tap) in pass.taps.iter().enumerate() {
                let start = (r * pass.row_step + tap.row) * cols + tap.col + x0;
                srcs[t] = unsafe { base.add(start) };
                // Lanes of the last vector still inside the source row (the rest read zero).
                let in_row = cols - (tap.col + x0 + (nv - 1) * LANES);
                masks[t] = mask(in_row);
            }
            for blk in 0..og.channels.div_ceil(CB) {
                let w = pass.weights.block(blk).as_ptr();
                unsafe {
                    match nv {
                        4 => finish_tile::<4>(
                            &srcs,
                            &masks,
                            ntaps,
                            plane,
                            sg.channels,
                            w,
                            blk,
                            b,
                            r,
                            x0,
                            last,
                            out,
                            og,
                            epi,
                            m,
                        ),
                        3 => finish_tile::<3>(
                            &srcs,
                            &masks,
                            ntaps,
                            plane,
                            sg.channels,
                            w,
                            blk,
                            b,
                            r,
                            x0,
                            last,
                            out,
                            og,
                            epi,
                            m,
                        ),
                        2 => finish_tile::<2>(
                            &srcs,
                            &masks,
                            ntaps,
                            plane,
                            sg.channels,
                            w,
                            blk,
                            b,
                            r,
                            x0,
                            last,
                            out,
                            og,
                            epi,
                            m,
                        ),
                        _ => finish_tile::<1>(
                            &srcs,
                            &masks,
                            ntaps,
                            plane,
                            sg.channels,
                            w,
                            blk,
                            b,
                            r,
                            x0,
                            last,
                            out,
                            og,
                            epi,
                            m,
                        ),
                    }
                }
            }
            x0 += nv * LANES;
        }
    }

    #[target_feature(enable = "avx512f")]
    #[inline]
    #[allow(clippy::too_many_arguments)] // the tile's operands and where it goes, hot path
    unsafe fn finish_tile<const N: usize>(
        srcs: &[*const f32; MAX_TAPS],
        masks: &[__mmask16; MAX_TAPS],
        ntaps: usize,
        cstride: usize,
        c_in: usize,
        w: *const f32,
        blk: usize,
        b: usize,
        r: usize,
        x0: usize,
        last: usize,
        out: *mut f32,
        og: Plane,
        epi: &Epilogue,
        m: &mut [Moments],
    ) {
        unsafe {
            // Only a row's last tile can read past the end of a source row.
            let full = masks[..ntaps].iter().all(|&m| m == 0xffff);
            let acc = match (full, ntaps) {
                (true, 9) => tile::<N, false, 9>(srcs, masks, cstride, c_in, w),
                (false, 9) => tile::<N, true, 9>(srcs, masks, cstride, c_in, w),
                (true, 4) => tile::<N, false, 4>(srcs, masks, cstride, c_in, w),
                (false, 4) => tile::<N, true, 4>(srcs, masks, cstride, c_in, w),
                (true, 2) => tile::<N, false, 2>(srcs, masks, cstride, c_in, w),
                (false, 2) => tile::<N, true, 2>(srcs, masks, cstride, c_in, w),
                (true, 1) => tile::<N, false, 1>(srcs, masks, cstride, c_in, w),
                (false, 1) => tile::<N, true, 1>(srcs, masks, cstride, c_in, w),
                (_, n) => unreachable!("{n} taps: passes have 1, 2, 4 or 9"),
            };
            let store_mask = mask(last);
            for (j, row) in acc.iter().enumerate() {
                let co = blk * CB + j;
                if co >= og.channels {
                    break;
                }
                let scale = _mm512_set1_ps(epi.scale.map_or(1.0, |s| s[co]));
                let shift = _mm512_set1_ps(epi.shift.map_or(0.0, |s| s[co]));
                let dst = out.add(og.at(b, co, r, x0));
                let mut sum = 0.0f32;
                let mut vals = [_mm512_setzero_ps(); N];
                for (v, a) in row.iter().enumerate() {
                    let mut y = _mm512_fmadd_ps(*a, scale, shift);
                    if epi.relu {
                        y = _mm512_max_ps(y, _mm512_setzero_ps());
                    }
                    vals[v] = y;
                    if v + 1 == N {
                        _mm512_mask_storeu_ps(dst.add(LANES * v), store_mask, y);
                        sum += _mm512_mask_reduce_add_ps(store_mask, y);
                    } else {
                        _mm512_storeu_ps(dst.add(LANES * v), y);
                        sum += _mm512_reduce_add_ps(y);
                    }
                }
                if !m.is_empty() {
                    let n = (N - 1) * LANES + last;
                    let mean = sum / n as f32;
                    let mv = _mm512_set1_ps(mean);
                    let mut m2 = 0.0f32;
                    for (v, y) in vals.iter().enumerate() {
                        let d = _mm512_sub_ps(*y, mv);
                        let sq = _mm512_mul_ps(d, d);
                        m2 += if v + 1 == N {
                            _mm512_mask_reduce_add_ps(store_mask, sq)
                        } else {
                            _mm512_reduce_add_ps(sq)
                        };
                    }
                    m[co].merge(Moments {
                        n: n as f64,
                        mean: mean as f64,
                        m2: m2 as f64,
                    });
                }
            }
        }
    }

    /// Weight gradient of one band of rows of image `b`. A tile is 4 output x 6 input
    /// channels of one tap (24 vector accumulators); per tile of channels, the rows are taken
    /// in sub-bands of 4 (their source and gradient rows stay in L1 while all taps use them),
    /// each tap's accumulators loaded and stored around a sub-band, one horizontal sum per tap
    /// and tile at the end.
    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn weight_grad_band(
        pass: &Pass,
        dout: &[f32],
        dg: Plane,
        b: usize,
        rows: std::ops::Range<usize>,
        g: &mut [f32],
    ) {
        const CO: usize = 4;
        const CI: usize = 6;
        const SUB: usize = 4;
        let sg = pass.src_plane;
        let (cols, plane) = (sg.cols(), sg.plane_len());
        let (c_out, c_in) = (dg.channels, sg.channels);
        let ntaps = pass.taps.len();
        let zeros = vec![0.0f32; dg.width.max(sg.cols()) + LANES];
        let nvec = dg.width.div_ceil(LANES);
        let tail = mask(dg.width - (nvec - 1) * LANES);
        let src_masks: Vec<__mmask16> = pass
            .taps
            .iter()
            .map(|tap| mask(cols - (tap.col + (nvec - 1) * LANES)))
            .collect();
        let mut accs = vec![[[_mm512_setzero_ps(); CI]; CO]; ntaps];
        for co0 in (0..c_out).step_by(CO) {
            for ci0 in (0..c_in).step_by(CI) {
                for a in accs.iter_mut() {
                    *a = [[_mm512_setzero_ps(); CI]; CO];
                }
                let mut r0 = rows.start;
                while r0 < rows.end {
                    let r1 = (r0 + SUB).min(rows.end);
                    for (t, tap) in pass.taps.iter().enumerate() {
                        let mut acc = accs[t];
                        for r in r0..r1 {
                            let d: [*const f32; CO] = std::array::from_fn(|j| {
                                if co0 + j < c_out {
                                    unsafe { dout.as_ptr().add(dg.at(b, co0 + j, r, 0)) }
                                } else {
                                    zeros.as_ptr()
                                }
                            });
                            let s: [*const f32; CI] = std::array::from_fn(|i| {
                                if ci0 + i < c_in {
                                    let off =
                                        (b * c_in + ci0 + i) * plane + (r * pass.row_step + tap.row) * cols + tap.col;
                                    unsafe { pass.src.as_ptr().add(off) }
                                } else {
                                    zeros.as_ptr()
                                }
                            });
                            for v in 0..nvec {
                                let (dm, sm) = if v + 1 == nvec {
                                    (tail, src_masks[t])
                                } else {
                                    (0xffff, 0xffff)
                                };
                                let dv: [__m512; CO] =
                                    std::array::from_fn(|j| unsafe { _mm512_maskz_loadu_ps(dm, d[j].add(v * LANES)) });
                                for i in 0..CI {
                                    let sv = unsafe { _mm512_maskz_loadu_ps(sm, s[i].add(v * LANES)) };
                                    for j in 0..CO {
                                        acc[j][i] = _mm512_fmadd_ps(dv[j], sv, acc[j][i]);
                                    }
                                }
                            }
                        }
                        accs[t] = acc;
                    }
                    r0 = r1;
                }
                for (t, acc) in accs.iter().enumerate() {
                    for j in 0..CO.min(c_out - co0) {
                        for i in 0..CI.min(c_in - ci0) {
                            g[(t * c_out + co0 + j) * c_in + ci0 + i] += _mm512_reduce_add_ps(acc[j][i]);
                        }
                    }
                }
            }
        }
    }
}

/// The AVX2 + FMA kernels: the AVX-512 ones' structure on 8-lane vectors and 16 registers
/// (a forward tile of [`CB`] channels x 2 vectors, 12 accumulators; a weight-gradient tile of 2
/// output x 6 input channels). Partial vectors load and store through lane masks. Written out
/// beside the AVX-512 module rather than generic over a vector type: the intrinsics, the mask
/// types and the tile shapes all differ, and a trait over them would have to inline across
/// `target_feature` boundaries in the hot loops.
#[cfg(target_arch = "x86_64")]
#[allow(clippy::needless_range_loop)] // index loops over register arrays unroll to straight-line FMAs
pub(crate) mod avx2 {
    use std::arch::x86_64::*;

    use super::*;

    /// f32 lanes of an AVX2 vector.
    pub(crate) const L: usize = 8;
    /// Vectors of a forward tile along a row (16 pixels).
    const NV: usize = 2;

    /// The first `valid` lanes of an 8-lane vector (all of them from 8 on), as a load/store mask.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn lanes(valid: usize) -> __m256i {
        _mm256_cmpgt_epi32(
            _mm256_set1_epi32(valid.min(L) as i32),
            _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
        )
    }

    /// The sum of the 8 lanes.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    pub(crate) fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
        let odd = _mm_movehdup_ps(s);
        let pairs = _mm_add_ps(s, odd);
        _mm_cvtss_f32(_mm_add_ss(pairs, _mm_movehl_ps(odd, pairs)))
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn tile<const N: usize, const MASKED: bool, const T: usize>(
        srcs: &[*const f32; MAX_TAPS],
        masks: &[__m256i; MAX_TAPS],
        cstride: usize,
        c_in: usize,
        w: *const f32,
    ) -> [[__m256; N]; CB] {
        let srcs: [*const f32; T] = std::array::from_fn(|t| srcs[t]);
        let mut acc = [[_mm256_setzero_ps(); N]; CB];
        unsafe {
            let mut wt = w;
            for ci in 0..c_in {
                let off = ci * cstride;
                for t in 0..T {
                    let p = srcs[t].add(off);
                    let mut xv = [_mm256_setzero_ps(); N];
                    for v in 0..N {
                        xv[v] = if MASKED && v + 1 == N {
                            _mm256_maskload_ps(p.add(L * v), masks[t])
                        } else {
                            _mm256_loadu_ps(p.add(L * v))
                        };
                    }
                    for j in 0..CB {
                        let wj = _mm256_set1_ps(*wt.add(j));
                        for v in 0..N {
                            acc[j][v] = _mm256_fmadd_ps(xv[v], wj, acc[j][v]);
                        }
                    }
                    wt = wt.add(CB);
                }
            }
        }
        acc
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn row(
        pass: &Pass,
        b: usize,
        r: usize,
        out: *mut f32,
        og: Plane,
        epi: &Epilogue,
        m: &mut [Moments],
    ) {
        let sg = pass.src_plane;
        let (cols, plane) = (sg.cols(), sg.plane_len());
        let base = unsafe { pass.src.as_ptr().add(b * sg.channels * plane) };
        let mut x0 = 0;
        while x0 < og.width {
            let nv = (og.width - x0).div_ceil(L).min(NV);
            let last = og.width.min(x0 + nv * L) - (x0 + (nv - 1) * L);
            let mut srcs = [std::ptr::null(); MAX_TAPS];
            let mut masks = [lanes(L); MAX_TAPS];
            let mut full = true;
            for (t, tap) in pass.taps.iter().enumerate() {
                let start = (r * pass.row_step + tap.row) * cols + tap.col + x0;
                srcs[t] = unsafe { base.add(start) };
                // Lanes of the last vector still inside the source row (the rest read zero).
                let in_row = cols - (tap.col + x0 + (nv - 1) * L);
                masks[t] = lanes(in_row);
                full &= in_row >= L;
            }
            let src = Tile {
                srcs: &srcs,
                masks: &masks,
                full,
                ntaps: pass.taps.len(),
                cstride: plane,
                c_in: sg.channels,
            };
            for blk in 0..og.channels.div_ceil(CB) {
                let w = pass.weights.block(blk).as_ptr();
                let at = At { blk, b, r, x0, last };
                unsafe {
                    if nv == 2 {
                        finish_tile::<2>(&src, w, at, out, og, epi, m);
                    } else {
                        finish_tile::<1>(&src, w, at, out, og, epi, m);
                    }
                }
            }
            x0 += nv * L;
        }
    }

    /// The sources of a row's tile: one pointer and last-vector mask per tap.
    struct Tile<'a> {
        srcs: &'a [*const f32; MAX_TAPS],
        masks: &'a [__m256i; MAX_TAPS],
        /// No tap's last vector reads past its source row.
        full: bool,
        ntaps: usize,
        cstride: usize,
        c_in: usize,
    }

    /// Where a tile's values go: channel block, image, row, first pixel, lanes of the last vector.
    #[derive(Clone, Copy)]
    struct At {
        blk: usize,
        b: usize,
        r: usize,
        x0: usize,
        last: usize,
    }

    #[target_feature(enable = "avx2,fma")]
    #[inline]
    unsafe fn finish_tile<const N: usize>(
        src: &Tile,
        w: *const f32,
        at: At,
        out: *mut f32,
        og: Plane,
        epi: &Epilogue,
        m: &mut [Moments],
    ) {
        let (s, k, cs, ci) = (src.srcs, src.masks, src.cstride, src.c_in);
        unsafe {
            let acc = match (src.full, src.ntaps) {
                (true, 9) => tile::<N, false, 9>(s, k, cs, ci, w),
                (false, 9) => tile::<N, true, 9>(s, k, cs, ci, w),
                (true, 4) => tile::<N, false, 4>(s, k, cs, ci, w),
                (false, 4) => tile::<N, true, 4>(s, k, cs, ci, w),
                (true, 2) => tile::<N, false, 2>(s, k, cs, ci, w),
                (false, 2) => tile::<N, true, 2>(s, k, cs, ci, w),
                (true, 1) => tile::<N, false, 1>(s, k, cs, ci, w),
                (false, 1) => tile::<N, true, 1>(s, k, cs, ci, w),
                (_, n) => unreachable!("{n} taps: passes have 1, 2, 4 or 9"),
            };
            let store_mask = lanes(at.last);
            let keep = _mm256_castsi256_ps(store_mask);
            for (j, row) in acc.iter().enumerate() {
                let co = at.blk * CB + j;
                if co >= og.channels {
                    break;
                }
                let scale = _mm256_set1_ps(epi.scale.map_or(1.0, |s| s[co]));
                let shift = _mm256_set1_ps(epi.shift.map_or(0.0, |s| s[co]));
                let dst = out.add(og.at(at.b, co, at.r, at.x0));
                let mut sum = 0.0f32;
                let mut vals = [_mm256_setzero_ps(); N];
                for (v, a) in row.iter().enumerate() {
                    let mut y = _mm256_fmadd_ps(*a, scale, shift);
                    if epi.relu {
                        y = _mm256_max_ps(y, _mm256_setzero_ps());
                    }
                    if v + 1 == N {
                        _mm256_maskstore_ps(dst.add(L * v), store_mask, y);
                        y = _mm256_and_ps(y, keep);
                    } else {
                        _mm256_storeu_ps(dst.add(L * v), y);
                    }
                    vals[v] = y;
                    sum += hsum(y);
                }
                if !m.is_empty() {
                    let n = (N - 1) * L + at.last;
                    let mean = sum / n as f32;
                    let mv = _mm256_set1_ps(mean);
                    let mut m2 = 0.0f32;
                    for (v, y) in vals.iter().enumerate() {
                        let mut d = _mm256_sub_ps(*y, mv);
                        if v + 1 == N {
                            d = _mm256_and_ps(d, keep);
                        }
                        m2 += hsum(_mm256_mul_ps(d, d));
                    }
                    m[co].merge(Moments {
                        n: n as f64,
                        mean: mean as f64,
                        m2: m2 as f64,
                    });
                }
            }
        }
    }

    /// Weight gradient of one band of rows of image `b`, as the AVX-512 kernel computes it: a
    /// tile of 2 output x 6 input channels of one tap (12 accumulators), rows in sub-bands of 4,
    /// one horizontal sum per tap and tile at the end.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn weight_grad_band(
        pass: &Pass,
        dout: &[f32],
        dg: Plane,
        b: usize,
        rows: std::ops::Range<usize>,
        g: &mut [f32],
    ) {
        const CO: usize = 2;
        const CI: usize = 6;
        const SUB: usize = 4;
        let sg = pass.src_plane;
        let (cols, plane) = (sg.cols(), sg.plane_len());
        let (c_out, c_in) = (dg.channels, sg.channels);
        let ntaps = pass.taps.len();
        let zeros = vec![0.0f32; dg.width.max(sg.cols()) + L];
        let nvec = dg.width.div_ceil(L);
        let tail = lanes(dg.width - (nvec - 1) * L);
        let src_masks: Vec<__m256i> = pass
            .taps
            .iter()
            .map(|tap| lanes(cols - (tap.col + (nvec - 1) * L)))
            .collect();
        let mut accs = vec![[[_mm256_setzero_ps(); CI]; CO]; ntaps];
        for co0 in (0..c_out).step_by(CO) {
            for ci0 in (0..c_in).step_by(CI) {
                for a in accs.iter_mut() {
                    *a = [[_mm256_setzero_ps(); CI]; CO];
                }
                let mut r0 = rows.start;
                while r0 < rows.end {
                    let r1 = (r0 + SUB).min(rows.end);
                    for (t, tap) in pass.taps.iter().enumerate() {
                        let mut acc = accs[t];
                        for r in r0..r1 {
                            let d: [*const f32; CO] = std::array::from_fn(|j| {
                                if co0 + j < c_out {
                                    unsafe { dout.as_ptr().add(dg.at(b, co0 + j, r, 0)) }
                                } else {
                                    zeros.as_ptr()
                                }
                            });
                            let s: [*const f32; CI] = std::array::from_fn(|i| {
                                if ci0 + i < c_in {
                                    let off =
                                        (b * c_in + ci0 + i) * plane + (r * pass.row_step + tap.row) * cols + tap.col;
                                    unsafe { pass.src.as_ptr().add(off) }
                                } else {
                                    zeros.as_ptr()
                                }
                            });
                            for v in 0..nvec {
                                let masked = v + 1 == nvec;
                                let dv: [__m256; CO] = std::array::from_fn(|j| unsafe {
                                    if masked {
                                        _mm256_maskload_ps(d[j].add(v * L), tail)
                                    } else {
                                        _mm256_loadu_ps(d[j].add(v * L))
                                    }
                                });
                                for i in 0..CI {
                                    let sv = unsafe {
                                        if masked {
                                            _mm256_maskload_ps(s[i].add(v * L), src_masks[t])
                                        } else {
                                            _mm256_loadu_ps(s[i].add(v * L))
                                        }
                                    };
                                    for j in 0..CO {
                                        acc[j][i] = _mm256_fmadd_ps(dv[j], sv, acc[j][i]);
                                    }
                                }
                            }
                        }
                        accs[t] = acc;
                    }
                    r0 = r1;
                }
                for (t, acc) in accs.iter().enumerate() {
                    for j in 0..CO.min(c_out - co0) {
                        for i in 0..CI.min(c_in - ci0) {
                            g[(t * c_out + co0 + j) * c_in + ci0 + i] += hsum(acc[j][i]);
                        }
                    }
                }
            }
        }
    }
}

/// The taps of a `k` x `k` convolution with stride 1, dilation `d` and "same" padding
/// `p = d * (k / 2)` on a source with border `pad >= p`, in kernel order.
pub fn taps_stride1(k: usize, d: usize, pad: usize) -> (Vec<Tap>, Vec<(usize, usize)>) {
    let p = d * (k / 2);
    assert!(
        pad >= p,
        "the source border {pad} is below the convolution's padding {p}"
    );
    let mut taps = Vec::new();
    let mut order = Vec::new();
    for ky in 0..k {
        for kx in 0..k {
            taps.push(Tap {
                row: ky * d + pad - p,
                col: kx * d + pad - p,
            });
            order.push((ky, kx));
        }
    }
    (taps, order)
}

/// The taps of the input gradient of [`taps_stride1`]: the flipped kernel over the output
/// gradient (border `pad >= p`).
pub fn taps_stride1_transposed(k: usize, d: usize, pad: usize) -> (Vec<Tap>, Vec<(usize, usize)>) {
    let p = d * (k / 2);
    assert!(
        pad >= p,
        "the gradient's border {pad} is below the convolution's padding {p}"
    );
    let mut taps = Vec::new();
    let mut order = Vec::new();
    for ky in 0..k {
        for kx in 0..k {
            taps.push(Tap {
                row: pad + p - ky * d,
                col: pad + p - kx * d,
            });
            order.push((ky, kx));
        }
    }
    (taps, order)
}

/// The taps of a 3x3, stride-2, padding-1 convolution over a deinterleaved source with border
/// `pad >= 1` ([`super::plane::deinterleave`]).
pub fn taps_stride2(src: Plane) -> (Vec<Tap>, Vec<(usize, usize)>) {
    assert!(src.pad >= 1, "a stride-2 convolution reads a border of 1");
    let even = src.cols().div_ceil(2);
    let mut taps = Vec::new();
    let mut order = Vec::new();
    for ky in 0..3 {
        for kx in 0..3 {
            let e = kx + src.pad - 1;
            let col = if e.is_multiple_of(2) { e / 2 } else { even + e / 2 };
            taps.push(Tap {
                row: ky + src.pad - 1,
                col,
            });
            order.push((ky, kx));
        }
    }
    (taps, order)
}

/// Output size of a convolution along one axis.
pub fn out_size(n: usize, k: usize, stride: usize, dilation: usize) -> usize {
    let p = dilation * (k / 2);
    (n + 2 * p - dilation * (k - 1) - 1) / stride + 1
}

/// The input gradient of a 3x3, stride-2, padding-1 convolution: `dout` (border >= 1) with
/// the forward weights `w` (`[c_out][c_in][3][3]`) into `dx` (geometry `xg`, interior
/// written, border left as it is).
pub fn input_grad_stride2(dout: &[f32], dg: Plane, w: &[f32], c_in: usize, dx: &mut [f32], xg: Plane) {
    assert!(dg.pad >= 1, "the output gradient needs a border of 1");
    assert_eq!(xg.channels, c_in);
    assert_eq!(
        (out_size(xg.height, 3, 2, 1), out_size(xg.width, 3, 2, 1)),
        (dg.height, dg.width)
    );
    let c_out = dg.channels;
    // Input row y = 2 t + py gets kernel rows ky with (y + 1 - ky) even, from output row
    // oy = (y + 1 - ky) / 2, i.e. padded gradient row t + (py + 1 - ky) / 2 + pad.
    let taps_1d = |parity: usize| -> Vec<(usize, usize)> {
        (0..3)
            .filter(|k| (parity + 3 - k).is_multiple_of(2))
            .map(|k| (k, (parity + 3 - k) / 2 - 1 + dg.pad))
            .collect()
    };
    for py in 0..2 {
        let h = (xg.height + 1 - py) / 2;
        if h == 0 {
            continue;
        }
        for px in 0..2 {
            let wd = (xg.width + 1 - px) / 2;
            if wd == 0 {
                continue;
            }
            let (ty, tx) = (taps_1d(py), taps_1d(px));
            let mut taps = Vec::new();
            let mut order = Vec::new();
            for &(ky, row) in &ty {
                for &(kx, col) in &tx {
                    taps.push(Tap { row, col });
                    order.push((ky, kx));
                }
            }
            let packed = Packed::transposed(w, c_out, c_in, [3, 3], &order);
            let cg = Plane::new(xg.batch, c_in, h, wd, 0);
            let mut class = vec![0.0f32; cg.len()];
            let pass = Pass {
                src: dout,
                src_plane: dg,
                row_step: 1,
                taps: &taps,
                weights: &packed,
            };
            pass.run(&mut class, cg, &Epilogue::default(), false);
            // Interleave the class into the interior of dx.
            let dxp = Out(dx.as_mut_ptr());
            (0..xg.batch * c_in).into_par_iter().for_each(|bc| {
                let (b, c) = (bc / c_in, bc % c_in);
                let p = dxp;
                for t in 0..h {
                    for j in 0..wd {
                        // SAFETY: plane (b, c) of dx is written by this item only.
                        unsafe { *p.0.add(xg.at(b, c, 2 * t + py, 2 * j + px)) = class[cg.at(b, c, t, j)] };
                    }
                }
            });
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::super::plane::{deinterleave, pad};
    use super::*;

    /// Deterministic values in [-1, 1] (also the sparse kernels' test data).
    pub(crate) fn data(n: usize, seed: u32) -> Vec<f32> {
        (0..n)
            .map(|i| {
                let h = (i as u32)
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(seed.wrapping_mul(40503));
                ((h >> 8) % 2001) as f32 / 1000.0 - 1.0
            })
            .collect()
    }

    /// The convolution as the definition reads, on unpadded NCHW.
    fn naive(x: &[f32], dims: [usize; 4], w: &[f32], c_out: usize, k: usize, s: usize, d: usize) -> Vec<f32> {
        let [b, c, h, wd] = dims;
        let p = (d * (k / 2)) as isize;
        let (ho, wo) = (out_size(h, k, s, d), out_size(wd, k, s, d));
        let mut out = vec![0.0f32; b * c_out * ho * wo];
        for bi in 0..b {
            for co in 0..c_out {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut acc = 0.0f32;
                        for ci in 0..c {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = (oy * s + ky * d) as isize - p;
                                    let ix = (ox * s + kx * d) as isize - p;
                                    if iy < 0 || ix < 0 || iy >= h as isize || ix >= wd as isize {
                                        continue;
                                    }
                                    acc += x[((bi * c + ci) * h + iy as usize) * wd + ix as usize]
                                        * w[((co * c + ci) * k + ky) * k + kx];
                                }
                            }
                        }
                        out[((bi * c_out + co) * ho + oy) * wo + ox] = acc;
                    }
                }
            }
        }
        out
    }

    fn close(a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len());
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!((x - y).abs() <= tol * (1.0 + y.abs()), "at {i}: {x} vs {y}");
        }
    }

    #[allow(clippy::too_many_arguments)] // the convolution's operands and the kernels to run it on
    fn forward(
        isa: Isa,
        x: &[f32],
        dims: [usize; 4],
        w: &[f32],
        c_out: usize,
        k: usize,
        s: usize,
        d: usize,
    ) -> Vec<f32> {
        let [b, c, h, wd] = dims;
        let xg = Plane::new(b, c, h, wd, d.max(1));
        let xp = pad(x, xg);
        let og = Plane::new(b, c_out, out_size(h, k, s, d), out_size(wd, k, s, d), 1);
        let mut out = vec![0.0f32; og.len()];
        let (src, taps, order) = if s == 2 {
            let (t, o) = taps_stride2(xg);
            (deinterleave(&xp, xg), t, o)
        } else {
            let (t, o) = taps_stride1(k, d, xg.pad);
            (xp, t, o)
        };
        let packed = Packed::forward(w, c_out, c, [k, k], &order);
        Pass {
            src: &src,
            src_plane: xg,
            row_step: s,
            taps: &taps,
            weights: &packed,
        }
        .run_on(isa, &mut out, og, &Epilogue::default(), false);
        super::super::plane::unpad(&out, og)
    }

    /// On every instruction set this CPU has.
    #[test]
    fn every_pass_equals_the_definition() {
        // Widths around the 8- and 16-lane vectors and 16- and 64-pixel tiles, odd channel counts.
        for isa in Isa::supported() {
            for &(c, co, h, w, k, s, d) in &[
                (3, 5, 7, 9, 3, 1, 1),
                (5, 7, 6, 70, 3, 1, 1),
                (4, 13, 5, 33, 3, 2, 1),
                (6, 6, 9, 17, 3, 2, 1),
                (3, 4, 8, 21, 3, 1, 2),
                (7, 11, 4, 19, 1, 1, 1),
                (2, 3, 3, 5, 3, 1, 1),
                (3, 6, 4, 24, 3, 1, 1),
            ] {
                let dims = [2, c, h, w];
                let x = data(2 * c * h * w, 1);
                let wt = data(co * c * k * k, 2);
                let got = forward(isa, &x, dims, &wt, co, k, s, d);
                close(&got, &naive(&x, dims, &wt, co, k, s, d), 1e-5);
            }
        }
    }

    /// The AVX2 tile sums each pixel in the AVX-512 tile's order with the same FMAs: the same
    /// values to the bit (checked where the CPU has both).
    #[test]
    fn the_avx2_forward_is_the_avx512_forward_to_the_bit() {
        let isas = Isa::supported();
        if !(isas.contains(&Isa::Avx512) && isas.contains(&Isa::Avx2)) {
            eprintln!("skipped: this CPU lacks AVX-512 or AVX2 ({isas:?})");
            return;
        }
        for &(c, co, h, w, s) in &[(5, 7, 6, 70, 1), (4, 13, 5, 33, 2), (3, 6, 4, 24, 1)] {
            let dims = [2, c, h, w];
            let x = data(2 * c * h * w, 8);
            let wt = data(co * c * 9, 9);
            let a = forward(Isa::Avx512, &x, dims, &wt, co, 3, s, 1);
            let b = forward(Isa::Avx2, &x, dims, &wt, co, 3, s, 1);
            assert!(a.iter().zip(&b).all(|(p, q)| p.to_bits() == q.to_bits()));
        }
    }

    /// On every instruction set this CPU has.
    #[test]
    fn gradients_equal_finite_sums_of_the_definition() {
        for isa in Isa::supported() {
            gradients_on(isa);
        }
    }

    fn gradients_on(isa: Isa) {
        // d/dx and d/dw of sum(out * r) for random r, against the definition applied to
        // unit directions: the transposed and weight passes are exact adjoints.
        for &(c, co, h, w, s) in &[(3, 4, 6, 20, 1), (4, 5, 7, 19, 2), (2, 3, 8, 8, 2), (7, 3, 5, 11, 1)] {
            let (k, d) = (3, 1);
            let dims = [2, c, h, w];
            let x = data(2 * c * h * w, 3);
            let wt = data(co * c * 9, 4);
            let (ho, wo) = (out_size(h, k, s, d), out_size(w, k, s, d));
            let r = data(2 * co * ho * wo, 5);
            let dg = Plane::new(2, co, ho, wo, 1);
            let rp = pad(&r, dg);
            let xg = Plane::new(2, c, h, w, 1);
            // Input gradient.
            let mut dx = vec![0.0f32; xg.len()];
            if s == 1 {
                let (taps, order) = taps_stride1_transposed(k, d, 1);
                let packed = Packed::transposed(&wt, co, c, [3, 3], &order);
                Pass {
                    src: &rp,
                    src_plane: dg,
                    row_step: 1,
                    taps: &taps,
                    weights: &packed,
                }
                .run_on(isa, &mut dx, xg, &Epilogue::default(), false);
            } else {
                input_grad_stride2(&rp, dg, &wt, c, &mut dx, xg);
            }
            let dx = super::super::plane::unpad(&dx, xg);
            let loss = |x: &[f32], w: &[f32]| -> f64 {
                naive(x, dims, w, co, k, s, d)
                    .iter()
                    .zip(&r)
                    .map(|(a, b)| (a * b) as f64)
                    .sum()
            };
            for i in (0..x.len()).step_by(7) {
                let mut e = vec![0.0f32; x.len()];
                e[i] = 1.0;
                let want = loss(&e, &wt);
                assert!((dx[i] as f64 - want).abs() < 1e-4, "dx[{i}] {} vs {want}", dx[i]);
            }
            // Weight gradient.
            let xp = pad(&x, xg);
            let (src, taps, order) = if s == 2 {
                let (t, o) = taps_stride2(xg);
                (deinterleave(&xp, xg), t, o)
            } else {
                let (t, o) = taps_stride1(3, 1, 1);
                (xp, t, o)
            };
            let packed = Packed::forward(&wt, co, c, [3, 3], &order);
            let g = Pass {
                src: &src,
                src_plane: xg,
                row_step: s,
                taps: &taps,
                weights: &packed,
            }
            .weight_grad_on(isa, &rp, dg);
            for (t, &(ky, kx)) in order.iter().enumerate() {
                for o in 0..co {
                    for i in 0..c {
                        let mut e = vec![0.0f32; wt.len()];
                        e[((o * c + i) * 3 + ky) * 3 + kx] = 1.0;
                        let want = loss(&x, &e);
                        let got = g[(t * co + o) * c + i] as f64;
                        assert!((got - want).abs() < 1e-3 * (1.0 + want.abs()), "dw {got} vs {want}");
                    }
                }
            }
        }
    }

    #[test]
    fn moments_of_the_output_are_those_of_its_values() {
        let (c, co, h, w) = (3, 8, 5, 37);
        let x = data(2 * c * h * w, 6);
        let wt = data(co * c * 9, 7);
        let xg = Plane::new(2, c, h, w, 1);
        let xp = pad(&x, xg);
        let og = Plane::new(2, co, h, w, 1);
        let (taps, order) = taps_stride1(3, 1, 1);
        let packed = Packed::forward(&wt, co, c, [3, 3], &order);
        let bias: Vec<f32> = (0..co).map(|i| i as f32).collect();
        let mut out = vec![0.0f32; og.len()];
        let epi = Epilogue {
            shift: Some(&bias),
            ..Default::default()
        };
        for isa in Isa::supported() {
            let m = Pass {
                src: &xp,
                src_plane: xg,
                row_step: 1,
                taps: &taps,
                weights: &packed,
            }
            .run_on(isa, &mut out, og, &epi, true)
            .expect("moments");
            let y = super::super::plane::unpad(&out, og);
            for o in 0..co {
                let vals: Vec<f32> = (0..2)
                    .flat_map(|b| y[(b * co + o) * h * w..(b * co + o + 1) * h * w].to_vec())
                    .collect();
                let want = Moments::of(&vals);
                assert!(
                    (m[o].mean - want.mean).abs() < 1e-5 && (m[o].variance() - want.variance()).abs() < 1e-5,
                    "{isa:?}"
                );
            }
        }
    }
}
