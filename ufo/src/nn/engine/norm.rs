//! Batch normalisation and ReLU, fused, on the engine's two layouts: padded NCHW planes
//! ([`Plane`]) and rows `[n, c]` (the sparse engine's features). Per-channel sums are
//! accumulated in f64 and merged in a fixed order, so results do not depend on the thread count.
//!
//! With `x_hat = (z - mean) * inv_std`, `y = gamma * x_hat + beta` and `a = max(0, y)`:
//! `d beta = sum dy`, `d gamma = sum dy * x_hat` and
//! `dz = gamma * inv_std * (dy - d beta / N - x_hat * d gamma / N)`, with `dy = da * [y > 0]`.
#![allow(unsafe_code)]

use rayon::prelude::*;

use super::conv::Moments;
use super::plane::Plane;

/// Per-channel statistics of a batch: mean and `1 / sqrt(var + eps)` (biased variance, as
/// burn's `batch_norm_train`).
#[derive(Clone, Debug, PartialEq)]
pub struct BatchStats {
    pub mean: Vec<f32>,
    pub var: Vec<f32>,
    pub inv_std: Vec<f32>,
}

impl BatchStats {
    pub fn from_moments(m: &[Moments], epsilon: f64) -> BatchStats {
        BatchStats {
            mean: m.iter().map(|m| m.mean as f32).collect(),
            var: m.iter().map(|m| m.variance() as f32).collect(),
            inv_std: m
                .iter()
                .map(|m| (1.0 / (m.variance() + epsilon).sqrt()) as f32)
                .collect(),
        }
    }

    /// `y = z * scale + shift` of batch normalisation with `gamma` and `beta`.
    pub fn affine(&self, gamma: &[f32], beta: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let scale: Vec<f32> = gamma.iter().zip(&self.inv_std).map(|(g, s)| g * s).collect();
        let shift = beta
            .iter()
            .zip(&self.mean)
            .zip(&scale)
            .map(|((b, m), s)| b - m * s)
            .collect();
        (scale, shift)
    }
}

/// Scale and shift of batch normalisation at inference (running statistics) after a
/// convolution with `bias`: folded into the convolution's epilogue.
pub fn folded(
    gamma: &[f32],
    beta: &[f32],
    running_mean: &[f32],
    running_var: &[f32],
    bias: Option<&[f32]>,
    epsilon: f64,
) -> (Vec<f32>, Vec<f32>) {
    let scale: Vec<f32> = gamma
        .iter()
        .zip(running_var)
        .map(|(g, v)| (*g as f64 / (*v as f64 + epsilon).sqrt()) as f32)
        .collect();
    let shift = (0..gamma.len())
        .map(|c| beta[c] + (bias.map_or(0.0, |b| b[c]) - running_mean[c]) * scale[c])
        .collect();
    (scale, shift)
}

/// `a` where the ReLU after the normalisation let `y` through (or there is none), else `+0.0`:
/// the gradient through it, as `if relu && y <= 0.0 { 0.0 } else { a }`. With bit masks, not
/// a branch: the branch kept the loops from vectorising (pass 1 on rows `[40000, 16]` with
/// half the values blocked: 1.8 ms on one thread and 5.5 ms on two with the branch, 1.2 and
/// 0.6 ms with the mask).
#[inline(always)]
fn relu_gate(relu: bool, y: f32, a: f32) -> f32 {
    let blocked = relu & (y <= 0.0);
    f32::from_bits(a.to_bits() & (blocked as u32).wrapping_sub(1))
}

/// Lanes of the partial sums of a row: independent accumulators, so that the loops vectorise
/// (one f32 accumulator would be a chain of dependent adds).
const LANES: usize = 16;

/// `(sum f(u, v).0, sum f(u, v).1)` over two rows of the same length, 16 partial sums each,
/// added in a fixed order. The rows come as slices, not indices, so that the loop has no
/// bounds checks and vectorises.
#[inline]
fn row_sums2(u: &[f32], v: &[f32], f: impl Fn(f32, f32) -> (f32, f32)) -> (f64, f64) {
    let (mut a, mut b) = ([0.0f32; LANES], [0.0f32; LANES]);
    let (cu, cv) = (u.chunks_exact(LANES), v[..u.len()].chunks_exact(LANES));
    let (ru, rv) = (cu.remainder(), cv.remainder());
    for (xu, xv) in cu.zip(cv) {
        for l in 0..LANES {
            let (x, y) = f(xu[l], xv[l]);
            a[l] += x;
            b[l] += y;
        }
    }
    let (mut sa, mut sb) = (0.0f64, 0.0f64);
    for l in 0..LANES {
        sa += a[l] as f64;
        sb += b[l] as f64;
    }
    for (&x, &y) in ru.iter().zip(rv) {
        let (x, y) = f(x, y);
        sa += x as f64;
        sb += y as f64;
    }
    (sa, sb)
}

/// Per-channel sums over planes: `f(row slice start, width) -> (x, y)` for every interior row,
/// items per (image, channel) plane, merged per channel in image order.
fn plane_sums(g: Plane, f: impl Fn(usize, usize) -> (f64, f64) + Sync) -> Vec<(f64, f64)> {
    let per: Vec<(f64, f64)> = (0..g.batch * g.channels)
        .into_par_iter()
        .map(|bc| {
            let (b, c) = (bc / g.channels, bc % g.channels);
            let mut s = (0.0f64, 0.0f64);
            for y in 0..g.height {
                let (x0, x1) = f(g.at(b, c, y, 0), c);
                s.0 += x0;
                s.1 += x1;
            }
            s
        })
        .collect();
    let mut total = vec![(0.0f64, 0.0f64); g.channels];
    for (bc, s) in per.into_iter().enumerate() {
        let c = bc % g.channels;
        total[c].0 += s.0;
        total[c].1 += s.1;
    }
    total
}

/// A raw pointer that may cross threads: each item writes its own channel.
#[derive(Clone, Copy)]
struct Out(*mut f32);
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

/// The two layouts a channel's values live in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Layout {
    /// Padded NCHW: the interior of every plane of channel c.
    Planes(Plane),
    /// Rows `[n, c]`, row-major.
    Rows { n: usize, c: usize },
}

impl Layout {
    pub fn channels(&self) -> usize {
        match *self {
            Layout::Planes(g) => g.channels,
            Layout::Rows { c, .. } => c,
        }
    }

    pub fn len(&self) -> usize {
        match *self {
            Layout::Planes(g) => g.len(),
            Layout::Rows { n, c } => n * c,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values per channel (N of the statistics).
    pub fn count(&self) -> usize {
        match *self {
            Layout::Planes(g) => g.pixels_per_channel(),
            Layout::Rows { n, .. } => n,
        }
    }
}

/// Moments of every channel.
pub fn moments(x: &[f32], layout: Layout) -> Vec<Moments> {
    assert_eq!(x.len(), layout.len());
    match layout {
        Layout::Rows { n, c } => {
            // Rows are read in blocks; per block, f32 sums across the row (they vectorise along
            // the channels), blocks merged in order with Chan's formula.
            let block = 256;
            let parts: Vec<Vec<Moments>> = (0..n.div_ceil(block))
                .into_par_iter()
                .map(|k| {
                    let rows = &x[k * block * c..((k + 1) * block).min(n) * c];
                    let m = rows.len() / c.max(1);
                    let mut sum = vec![0.0f32; c];
                    for row in rows.chunks_exact(c) {
                        for (s, v) in sum.iter_mut().zip(row) {
                            *s += v;
                        }
                    }
                    let mean: Vec<f32> = sum.iter().map(|s| s / m as f32).collect();
                    let mut m2 = vec![0.0f32; c];
                    for row in rows.chunks_exact(c) {
                        for ((q, v), mu) in m2.iter_mut().zip(row).zip(&mean) {
                            *q += (v - mu) * (v - mu);
                        }
                    }
                    (0..c)
                        .map(|ch| Moments {
                            n: m as f64,
                            mean: mean[ch] as f64,
                            m2: m2[ch] as f64,
                        })
                        .collect()
                })
                .collect();
            let mut total = vec![Moments::default(); c];
            for p in parts {
                for (t, v) in total.iter_mut().zip(p) {
                    t.merge(v);
                }
            }
            total
        }
        Layout::Planes(g) => {
            let w = g.width;
            let n = g.pixels_per_channel() as f64;
            let row = |start: usize| &x[start..start + w];
            let sums = plane_sums(g, |start, _| row_sums2(row(start), row(start), |v, _| (v, 0.0)));
            let means: Vec<f64> = sums.iter().map(|s| s.0 / n).collect();
            let m2 = plane_sums(g, |start, c| {
                let m = means[c] as f32;
                row_sums2(row(start), row(start), |v, _| ((v - m) * (v - m), 0.0))
            });
            (0..g.channels)
                .map(|c| {
                    // The f32 deviations are taken from the f32 mean; correct the f64 sum for the
                    // difference between the two means.
                    let d = means[c] - means[c] as f32 as f64;
                    Moments {
                        n,
                        mean: means[c],
                        m2: (m2[c].0 - n * d * d).max(0.0),
                    }
                })
                .collect()
        }
    }
}

/// `a = max(0, z * scale + shift)` (or without the max), per channel; the border of planes is
/// left as it is in `a`.
pub fn affine(z: &[f32], layout: Layout, scale: &[f32], shift: &[f32], relu: bool, a: &mut [f32]) {
    assert_eq!(z.len(), layout.len());
    assert_eq!(a.len(), layout.len());
    let f = |v: f32, c: usize| {
        let y = v * scale[c] + shift[c];
        if relu { y.max(0.0) } else { y }
    };
    match layout {
        Layout::Rows { c, .. } => a.par_chunks_mut(c * 256).zip(z.par_chunks(c * 256)).for_each(|(a, z)| {
            for (row_a, row_z) in a.chunks_exact_mut(c).zip(z.chunks_exact(c)) {
                for (ch, (o, v)) in row_a.iter_mut().zip(row_z).enumerate() {
                    *o = f(*v, ch);
                }
            }
        }),
        Layout::Planes(g) => {
            let out = Out(a.as_mut_ptr());
            (0..g.batch * g.channels).into_par_iter().for_each(|bc| {
                let (b, c) = (bc / g.channels, bc % g.channels);
                let p = out;
                let (sc, sh) = (scale[c], shift[c]);
                for y in 0..g.height {
                    let start = g.at(b, c, y, 0);
                    // SAFETY: plane (b, c) is written by this item only.
                    let dst = unsafe { std::slice::from_raw_parts_mut(p.0.add(start), g.width) };
                    for (o, &v) in dst.iter_mut().zip(&z[start..start + g.width]) {
                        let y = v * sc + sh;
                        *o = if relu { y.max(0.0) } else { y };
                    }
                }
            });
        }
    }
}

/// Gradients of batch normalisation (batch statistics) and the optional ReLU after it.
#[derive(Clone, Debug, PartialEq)]
pub struct NormGrads {
    pub dz: Vec<f32>,
    pub dgamma: Vec<f32>,
    pub dbeta: Vec<f32>,
    /// The gradient of a bias added before the normalisation: exactly zero (see [`backward`]).
    pub dbias: Vec<f32>,
}

/// The backward of `a = relu(gamma * (z - mean) * inv_std + beta)` with batch statistics;
/// `dz` keeps a zero border for planes.
pub fn backward(
    z: &[f32],
    da: &[f32],
    layout: Layout,
    stats: &BatchStats,
    gamma: &[f32],
    beta: &[f32],
    relu: bool,
) -> NormGrads {
    assert_eq!(z.len(), layout.len());
    assert_eq!(da.len(), layout.len());
    let channels = layout.channels();
    let n = layout.count() as f64;
    let (scale, shift) = stats.affine(gamma, beta);
    // Pass 1: d beta and d gamma per channel.
    let sums: Vec<(f64, f64)> = match layout {
        Layout::Rows { n: rows, c } => {
            let block = 256;
            let parts: Vec<Vec<(f64, f64)>> = (0..rows.div_ceil(block))
                .into_par_iter()
                .map(|k| {
                    let (r0, r1) = (k * block, ((k + 1) * block).min(rows));
                    let (mut sb, mut sg) = (vec![0.0f32; c], vec![0.0f32; c]);
                    // Every slice of length c, indexed by channel: no bounds checks.
                    let (sc, sh, mean, is) = (&scale[..c], &shift[..c], &stats.mean[..c], &stats.inv_std[..c]);
                    let (b, g) = (&mut sb[..c], &mut sg[..c]);
                    for (zr, dr) in z[r0 * c..r1 * c]
                        .chunks_exact(c)
                        .zip(da[r0 * c..r1 * c].chunks_exact(c))
                    {
                        let (zr, dr) = (&zr[..c], &dr[..c]);
                        for ch in 0..c {
                            let d = relu_gate(relu, zr[ch] * sc[ch] + sh[ch], dr[ch]);
                            b[ch] += d;
                            g[ch] += d * ((zr[ch] - mean[ch]) * is[ch]);
                        }
                    }
                    sb.iter().zip(&sg).map(|(&a, &b)| (a as f64, b as f64)).collect()
                })
                .collect();
            let mut total = vec![(0.0f64, 0.0f64); c];
            for p in parts {
                for (t, v) in total.iter_mut().zip(p) {
                    t.0 += v.0;
                    t.1 += v.1;
                }
            }
            total
        }
        Layout::Planes(g) => plane_sums(g, |start, c| {
            let (m, s, sc, sh) = (stats.mean[c], stats.inv_std[c], scale[c], shift[c]);
            let w = g.width;
            row_sums2(&z[start..start + w], &da[start..start + w], |v, a| {
                let d = relu_gate(relu, v * sc + sh, a);
                (d, d * ((v - m) * s))
            })
        }),
    };
    // Pass 2: dz.
    // Per channel: gamma * inv_std, mean dy and mean dy * x_hat, one array each (the rows'
    // loop indexes them by channel).
    let kc: Vec<f32> = (0..channels).map(|c| gamma[c] * stats.inv_std[c]).collect();
    let kb: Vec<f32> = sums.iter().map(|s| (s.0 / n) as f32).collect();
    let kg: Vec<f32> = sums.iter().map(|s| (s.1 / n) as f32).collect();
    let mut dz = vec![0.0f32; layout.len()];
    match layout {
        Layout::Rows { c, .. } => {
            let (sc, sh, mean, is) = (&scale[..c], &shift[..c], &stats.mean[..c], &stats.inv_std[..c]);
            let (kc, kb, kg) = (&kc[..c], &kb[..c], &kg[..c]);
            dz.par_chunks_mut(c * 256)
                .zip(z.par_chunks(c * 256).zip(da.par_chunks(c * 256)))
                .for_each(|(out, (zb, db))| {
                    for (orow, (zr, dr)) in out.chunks_exact_mut(c).zip(zb.chunks_exact(c).zip(db.chunks_exact(c))) {
                        let (orow, zr, dr) = (&mut orow[..c], &zr[..c], &dr[..c]);
                        for ch in 0..c {
                            let (v, d) = (zr[ch], relu_gate(relu, zr[ch] * sc[ch] + sh[ch], dr[ch]));
                            orow[ch] = kc[ch] * (d - kb[ch] - (v - mean[ch]) * is[ch] * kg[ch]);
                        }
                    }
                })
        }
        Layout::Planes(g) => {
            let out = Out(dz.as_mut_ptr());
            (0..g.batch * g.channels).into_par_iter().for_each(|bc| {
                let (b, c) = (bc / g.channels, bc % g.channels);
                let p = out;
                let (m, s, sc, sh) = (stats.mean[c], stats.inv_std[c], scale[c], shift[c]);
                let (kc, kb, kg) = (kc[c], kb[c], kg[c]);
                for y in 0..g.height {
                    let start = g.at(b, c, y, 0);
                    // SAFETY: plane (b, c) is written by this item only.
                    let dst = unsafe { std::slice::from_raw_parts_mut(p.0.add(start), g.width) };
                    for ((o, &v), &a) in dst
                        .iter_mut()
                        .zip(&z[start..start + g.width])
                        .zip(&da[start..start + g.width])
                    {
                        let d = relu_gate(relu, v * sc + sh, a);
                        *o = kc * (d - kb - (v - m) * s * kg);
                    }
                }
            });
        }
    }
    // sum dz = k (sum dy - N mean dy - sum x_hat * ...) = 0, as sum x_hat = 0: a bias before
    // batch normalisation gets no gradient (its tiny rounding residue would drive Adam's
    // normalised step like a signal).
    let dbias = vec![0.0f32; channels];
    NormGrads {
        dz,
        dgamma: sums.iter().map(|s| s.1 as f32).collect(),
        dbeta: sums.iter().map(|s| s.0 as f32).collect(),
        dbias,
    }
}

/// `sum` of every channel's values (f64 accumulation, fixed order).
pub fn channel_sums(x: &[f32], layout: Layout) -> Vec<f32> {
    match layout {
        Layout::Planes(g) => plane_sums(g, |start, _| {
            let row = &x[start..start + g.width];
            row_sums2(row, row, |v, _| (v, 0.0))
        })
        .into_iter()
        .map(|s| s.0 as f32)
        .collect(),
        Layout::Rows { n, c } => {
            let block = 256;
            let parts: Vec<Vec<f32>> = (0..n.div_ceil(block))
                .into_par_iter()
                .map(|k| {
                    let mut s = vec![0.0f32; c];
                    for row in x[k * block * c..((k + 1) * block).min(n) * c].chunks_exact(c) {
                        for (a, v) in s.iter_mut().zip(row) {
                            *a += v;
                        }
                    }
                    s
                })
                .collect();
            let mut total = vec![0.0f64; c];
            for p in parts {
                for (t, v) in total.iter_mut().zip(p) {
                    *t += v as f64;
                }
            }
            total.into_iter().map(|v| v as f32).collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: u64) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as u64 * 2654435761 + seed * 97) % 1999) as f32 / 999.0 - 1.0)
            .collect()
    }

    #[test]
    fn the_relu_gate_is_the_branch_it_replaces() {
        let values = [
            -1.0f32,
            -0.0,
            0.0,
            1e-30,
            2.0,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for &y in &values {
            for &a in &values {
                for relu in [false, true] {
                    let want = if relu && y <= 0.0 { 0.0 } else { a };
                    assert_eq!(
                        relu_gate(relu, y, a).to_bits(),
                        want.to_bits(),
                        "relu {relu}, y {y}, a {a}"
                    );
                }
            }
        }
    }

    #[test]
    fn the_backward_matches_finite_differences() {
        for layout in [Layout::Rows { n: 37, c: 3 }, Layout::Planes(Plane::new(2, 3, 4, 5, 1))] {
            let mut z = data(layout.len(), 1);
            if let Layout::Planes(g) = layout {
                let zp = super::super::plane::pad(&super::super::plane::unpad(&z, g), g);
                z = zp;
            }
            let r = data(layout.len(), 2);
            let (gamma, beta) = (vec![1.3f32, -0.7, 0.4], vec![0.1f32, 0.2, -0.3]);
            let loss = |z: &[f32]| -> f64 {
                let s = BatchStats::from_moments(&moments(z, layout), 1e-5);
                let (scale, shift) = s.affine(&gamma, &beta);
                let mut a = vec![0.0f32; layout.len()];
                affine(z, layout, &scale, &shift, true, &mut a);
                a.iter().zip(&r).map(|(a, r)| (a * r) as f64).sum()
            };
            let s = BatchStats::from_moments(&moments(&z, layout), 1e-5);
            let g = backward(&z, &r, layout, &s, &gamma, &beta, true);
            let h = 1e-2f32;
            for i in (0..layout.len()).step_by(5) {
                if let Layout::Planes(p) = layout
                    && super::super::plane::unpad(&(0..p.len()).map(|k| (k == i) as u8 as f32).collect::<Vec<_>>(), p)
                        .iter()
                        .all(|&v| v == 0.0)
                {
                    continue; // a border value: not an input of the normalisation
                }
                let (mut zp, mut zm) = (z.clone(), z.clone());
                zp[i] += h;
                zm[i] -= h;
                let fd = (loss(&zp) - loss(&zm)) / (2.0 * h as f64);
                assert!(
                    (g.dz[i] as f64 - fd).abs() < 2e-3,
                    "{layout:?} dz[{i}] {} vs {fd}",
                    g.dz[i]
                );
            }
            let sums = channel_sums(&g.dz, layout);
            assert!(sums.iter().all(|v| v.abs() < 1e-4), "sum dz is zero: {sums:?}");
        }
    }
}
