//! Bilinear resizing of padded NCHW activations with burn's coordinate conventions (`flex`'s
//! `interpolate`: `align_corners` maps corners to corners, otherwise half-pixel centres), and
//! its backward (each output value's weights scattered back to its four inputs).
#![allow(unsafe_code)]

use rayon::prelude::*;

use super::plane::Plane;

/// One output coordinate: the two input samples and the weight of the second.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Sample {
    low: usize,
    high: usize,
    weight: f32,
}

/// The samples of one axis, as `flex` computes them.
fn axis(n_in: usize, n_out: usize, align_corners: bool) -> Vec<Sample> {
    let ratio = if align_corners {
        (n_in as f64 - 1.0) / (n_out.max(1) - 1).max(1) as f64
    } else {
        n_in as f64 / n_out as f64
    };
    (0..n_out)
        .map(|o| {
            let c = if align_corners {
                o as f64 * ratio
            } else {
                (o as f64 + 0.5) * ratio - 0.5
            };
            let low = (c.floor().max(0.0)) as usize;
            let low = low.min(n_in - 1);
            let high = (low + 1).min(n_in - 1);
            Sample {
                low,
                high,
                weight: (c - low as f64).max(0.0) as f32,
            }
        })
        .collect()
}

#[derive(Clone, Copy)]
struct Out(*mut f32);
unsafe impl Send for Out {}
unsafe impl Sync for Out {}

/// Resizes the interior of `x` (geometry `xg`) into the interior of `y` (geometry `yg`, same
/// batch and channels).
pub fn forward(x: &[f32], xg: Plane, y: &mut [f32], yg: Plane, align_corners: bool) {
    assert_eq!((xg.batch, xg.channels), (yg.batch, yg.channels));
    assert_eq!((x.len(), y.len()), (xg.len(), yg.len()));
    let (ys, xs) = (
        axis(xg.height, yg.height, align_corners),
        axis(xg.width, yg.width, align_corners),
    );
    let out = Out(y.as_mut_ptr());
    (0..yg.batch * yg.channels).into_par_iter().for_each(|bc| {
        let (b, c) = (bc / yg.channels, bc % yg.channels);
        let p = out;
        for (oy, sy) in ys.iter().enumerate() {
            let (r0, r1) = (xg.at(b, c, sy.low, 0), xg.at(b, c, sy.high, 0));
            let dst = yg.at(b, c, oy, 0);
            for (ox, sx) in xs.iter().enumerate() {
                let (pa, pb, pc, pd) = (x[r0 + sx.low], x[r0 + sx.high], x[r1 + sx.low], x[r1 + sx.high]);
                let (wx, wy) = (sx.weight, sy.weight);
                let v = pa * (1.0 - wx) * (1.0 - wy) + pb * wx * (1.0 - wy) + pc * (1.0 - wx) * wy + pd * wx * wy;
                // SAFETY: plane (b, c) of y is written by this item only.
                unsafe { *p.0.add(dst + ox) = v };
            }
        }
    });
}

/// The gradient of [`forward`] with respect to `x`: `dy` (geometry `yg`) into `dx` (geometry
/// `xg`, interior accumulated into, border untouched).
pub fn backward(dy: &[f32], yg: Plane, dx: &mut [f32], xg: Plane, align_corners: bool) {
    assert_eq!((xg.batch, xg.channels), (yg.batch, yg.channels));
    assert_eq!((dx.len(), dy.len()), (xg.len(), yg.len()));
    let (ys, xs) = (
        axis(xg.height, yg.height, align_corners),
        axis(xg.width, yg.width, align_corners),
    );
    let out = Out(dx.as_mut_ptr());
    (0..yg.batch * yg.channels).into_par_iter().for_each(|bc| {
        let (b, c) = (bc / yg.channels, bc % yg.channels);
        let p = out;
        for (oy, sy) in ys.iter().enumerate() {
            let (r0, r1) = (xg.at(b, c, sy.low, 0), xg.at(b, c, sy.high, 0));
            let src = yg.at(b, c, oy, 0);
            for (ox, sx) in xs.iter().enumerate() {
                let g = dy[src + ox];
                let (wx, wy) = (sx.weight, sy.weight);
                // SAFETY: plane (b, c) of dx is written by this item only.
                unsafe {
                    *p.0.add(r0 + sx.low) += g * (1.0 - wx) * (1.0 - wy);
                    *p.0.add(r0 + sx.high) += g * wx * (1.0 - wy);
                    *p.0.add(r1 + sx.low) += g * (1.0 - wx) * wy;
                    *p.0.add(r1 + sx.high) += g * wx * wy;
                }
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn corners_map_to_corners_and_the_backward_is_the_adjoint() {
        let xg = Plane::new(1, 2, 3, 4, 1);
        let yg = Plane::new(1, 2, 5, 7, 1);
        let x: Vec<f32> = (0..xg.len()).map(|i| (i % 11) as f32).collect();
        let x = super::super::plane::pad(&super::super::plane::unpad(&x, xg), xg);
        for align in [true, false] {
            let mut y = vec![0.0f32; yg.len()];
            forward(&x, xg, &mut y, yg, align);
            if align {
                assert_eq!(y[yg.at(0, 1, 0, 0)], x[xg.at(0, 1, 0, 0)]);
                assert_eq!(y[yg.at(0, 1, 4, 6)], x[xg.at(0, 1, 2, 3)]);
            }
            // <forward(x), r> = <x, backward(r)> for any r.
            let r: Vec<f32> = (0..yg.len()).map(|i| ((i * 7) % 5) as f32 - 2.0).collect();
            let r = super::super::plane::pad(&super::super::plane::unpad(&r, yg), yg);
            let mut dx = vec![0.0f32; xg.len()];
            backward(&r, yg, &mut dx, xg, align);
            let lhs: f64 = y.iter().zip(&r).map(|(a, b)| (a * b) as f64).sum();
            let rhs: f64 = x.iter().zip(&dx).map(|(a, b)| (a * b) as f64).sum();
            assert!((lhs - rhs).abs() < 1e-3, "{lhs} vs {rhs}");
        }
    }
}
