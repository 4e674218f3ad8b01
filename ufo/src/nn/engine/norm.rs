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

    /// Calls `f(index)` for every value of channel `c`, in a fixed order.
    #[inline]
    fn for_each(&self, c: usize, mut f: impl FnMut(usize)) {
        match *self {
            Layout::Planes(g) => {
                for b in 0..g.batch {
                    for y in 0..g.height {
                        let start = g.at(b, c, y, 0);
                        for i in start..start + g.width {
                            f(i);
                        }
                    }
                }
            }
            Layout::Rows { n, c: channels } => {
                for r in 0..n {
                    f(r * channels + c);
                }
            }
        }
    }
}

/// Moments of every channel.
pub fn moments(x: &[f32], layout: Layout) -> Vec<Moments> {
    assert_eq!(x.len(), layout.len());
    match layout {
        Layout::Rows { n, c } => {
            // Rows are read in blocks (one pass over memory); blocks merge in order.
            let block = 1024;
            let parts: Vec<Vec<Moments>> = (0..n.div_ceil(block))
                .into_par_iter()
                .map(|k| {
                    let rows = &x[k * block * c..((k + 1) * block).min(n) * c];
                    let m = rows.len() / c.max(1);
                    (0..c)
                        .map(|ch| {
                            let mean = (0..m).map(|r| rows[r * c + ch] as f64).sum::<f64>() / m as f64;
                            let m2 = (0..m).map(|r| (rows[r * c + ch] as f64 - mean).powi(2)).sum();
                            Moments { n: m as f64, mean, m2 }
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
        Layout::Planes(_) => (0..layout.channels())
            .into_par_iter()
            .map(|c| {
                let (mut s, mut n) = (0.0f64, 0usize);
                layout.for_each(c, |i| {
                    s += x[i] as f64;
                    n += 1;
                });
                let mean = s / n.max(1) as f64;
                let mut m2 = 0.0f64;
                layout.for_each(c, |i| m2 += (x[i] as f64 - mean).powi(2));
                Moments { n: n as f64, mean, m2 }
            })
            .collect(),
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
                for y in 0..g.height {
                    let start = g.at(b, c, y, 0);
                    for i in start..start + g.width {
                        // SAFETY: plane (b, c) is written by this item only.
                        unsafe { *p.0.add(i) = f(z[i], c) };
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
    /// `sum dz` per channel: the gradient of a bias added before the normalisation.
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
    let dy = |i: usize, c: usize| -> f32 {
        if relu && z[i] * scale[c] + shift[c] <= 0.0 {
            0.0
        } else {
            da[i]
        }
    };
    // Pass 1: d beta and d gamma per channel.
    let sums: Vec<(f64, f64)> = match layout {
        Layout::Rows { n: rows, c } => {
            let block = 1024;
            let parts: Vec<Vec<(f64, f64)>> = (0..rows.div_ceil(block))
                .into_par_iter()
                .map(|k| {
                    let mut s = vec![(0.0f64, 0.0f64); c];
                    for r in k * block..((k + 1) * block).min(rows) {
                        for (ch, acc) in s.iter_mut().enumerate() {
                            let i = r * c + ch;
                            let g = dy(i, ch) as f64;
                            acc.0 += g;
                            acc.1 += g * ((z[i] - stats.mean[ch]) * stats.inv_std[ch]) as f64;
                        }
                    }
                    s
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
        Layout::Planes(_) => (0..channels)
            .into_par_iter()
            .map(|c| {
                let (mut sb, mut sg) = (0.0f64, 0.0f64);
                layout.for_each(c, |i| {
                    let g = dy(i, c) as f64;
                    sb += g;
                    sg += g * ((z[i] - stats.mean[c]) * stats.inv_std[c]) as f64;
                });
                (sb, sg)
            })
            .collect(),
    };
    // Pass 2: dz.
    let k: Vec<(f32, f32, f32)> = (0..channels)
        .map(|c| {
            (
                gamma[c] * stats.inv_std[c],
                (sums[c].0 / n) as f32,
                (sums[c].1 / n) as f32,
            )
        })
        .collect();
    let mut dz = vec![0.0f32; layout.len()];
    let grad = |i: usize, c: usize| {
        let x_hat = (z[i] - stats.mean[c]) * stats.inv_std[c];
        k[c].0 * (dy(i, c) - k[c].1 - x_hat * k[c].2)
    };
    match layout {
        Layout::Rows { c, .. } => dz.par_chunks_mut(c * 256).enumerate().for_each(|(blk, out)| {
            for (j, o) in out.iter_mut().enumerate() {
                let i = blk * c * 256 + j;
                *o = grad(i, i % c);
            }
        }),
        Layout::Planes(g) => {
            let out = Out(dz.as_mut_ptr());
            (0..g.batch * g.channels).into_par_iter().for_each(|bc| {
                let (b, c) = (bc / g.channels, bc % g.channels);
                let p = out;
                for y in 0..g.height {
                    let start = g.at(b, c, y, 0);
                    for i in start..start + g.width {
                        // SAFETY: plane (b, c) is written by this item only.
                        unsafe { *p.0.add(i) = grad(i, c) };
                    }
                }
            });
        }
    }
    let dbias = channel_sums(&dz, layout);
    NormGrads {
        dz,
        dgamma: sums.iter().map(|s| s.1 as f32).collect(),
        dbeta: sums.iter().map(|s| s.0 as f32).collect(),
        dbias,
    }
}

/// `sum` of every channel's values (f64 accumulation, fixed order).
pub fn channel_sums(x: &[f32], layout: Layout) -> Vec<f32> {
    (0..layout.channels())
        .into_par_iter()
        .map(|c| {
            let mut s = 0.0f64;
            layout.for_each(c, |i| s += x[i] as f64);
            s as f32
        })
        .collect()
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
            assert!(g.dbias.iter().all(|v| v.abs() < 1e-4), "sum dz is zero: {:?}", g.dbias);
        }
    }
}
