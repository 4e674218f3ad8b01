//! The engine's layout of dense activations: NCHW with a zero border (`pad` rows and columns on
//! every side of every plane), so that 3x3 convolutions read their neighbourhoods without
//! bounds checks and vectors run along image rows.

/// The geometry of a padded NCHW activation: `batch` images of `channels` planes, each
/// `height` x `width` inside a border of `pad` zeros. Row-major, `rows() x cols()` a plane.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Plane {
    pub batch: usize,
    pub channels: usize,
    pub height: usize,
    pub width: usize,
    pub pad: usize,
}

impl Plane {
    pub fn new(batch: usize, channels: usize, height: usize, width: usize, pad: usize) -> Plane {
        Plane {
            batch,
            channels,
            height,
            width,
            pad,
        }
    }

    /// The geometry of a tensor of shape `[B, C, H + 2 pad, W + 2 pad]`.
    pub fn of_shape(shape: &[usize], pad: usize) -> Plane {
        assert_eq!(shape.len(), 4, "padded activations are [B, C, H + 2p, W + 2p]");
        assert!(
            shape[2] > 2 * pad && shape[3] > 2 * pad,
            "shape {shape:?} is smaller than its border {pad}"
        );
        Plane::new(shape[0], shape[1], shape[2] - 2 * pad, shape[3] - 2 * pad, pad)
    }

    /// Rows of a plane, border included.
    pub fn rows(&self) -> usize {
        self.height + 2 * self.pad
    }

    /// Columns of a plane, border included.
    pub fn cols(&self) -> usize {
        self.width + 2 * self.pad
    }

    /// Values of one plane.
    pub fn plane_len(&self) -> usize {
        self.rows() * self.cols()
    }

    /// Values of the whole activation.
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.plane_len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The tensor shape `[B, C, rows, cols]`.
    pub fn shape(&self) -> [usize; 4] {
        [self.batch, self.channels, self.rows(), self.cols()]
    }

    /// Offset of the start of plane (b, c).
    pub fn plane(&self, b: usize, c: usize) -> usize {
        (b * self.channels + c) * self.plane_len()
    }

    /// Offset of interior pixel (y, x) of plane (b, c).
    pub fn at(&self, b: usize, c: usize, y: usize, x: usize) -> usize {
        self.plane(b, c) + (y + self.pad) * self.cols() + x + self.pad
    }

    /// The same activation with another channel count.
    pub fn with_channels(&self, channels: usize) -> Plane {
        Plane { channels, ..*self }
    }

    /// Values counted by per-channel statistics: `B * H * W`.
    pub fn pixels_per_channel(&self) -> usize {
        self.batch * self.height * self.width
    }
}

/// Copies an unpadded NCHW tensor into the padded layout.
pub fn pad(x: &[f32], g: Plane) -> Vec<f32> {
    assert_eq!(x.len(), g.batch * g.channels * g.height * g.width, "unpadded size");
    let mut out = vec![0.0f32; g.len()];
    for b in 0..g.batch {
        for c in 0..g.channels {
            for y in 0..g.height {
                let src = ((b * g.channels + c) * g.height + y) * g.width;
                let dst = g.at(b, c, y, 0);
                out[dst..dst + g.width].copy_from_slice(&x[src..src + g.width]);
            }
        }
    }
    out
}

/// The interior of a padded activation as an unpadded NCHW tensor.
pub fn unpad(x: &[f32], g: Plane) -> Vec<f32> {
    assert_eq!(x.len(), g.len(), "padded size");
    let mut out = Vec::with_capacity(g.batch * g.channels * g.height * g.width);
    for b in 0..g.batch {
        for c in 0..g.channels {
            for y in 0..g.height {
                let src = g.at(b, c, y, 0);
                out.extend_from_slice(&x[src..src + g.width]);
            }
        }
    }
    out
}

/// The same activation with another border (copies; the border is zero).
pub fn repad(x: &[f32], g: Plane, pad: usize) -> (Vec<f32>, Plane) {
    let h = Plane { pad, ..g };
    let mut out = vec![0.0f32; h.len()];
    for b in 0..g.batch {
        for c in 0..g.channels {
            for y in 0..g.height {
                let (s, d) = (g.at(b, c, y, 0), h.at(b, c, y, 0));
                out[d..d + g.width].copy_from_slice(&x[s..s + g.width]);
            }
        }
    }
    (out, h)
}

/// Every other column in a separate half row: a padded row `[c0 c1 c2 c3 ...]` becomes
/// `[c0 c2 ... | c1 c3 ...]` (even columns first, `cols().div_ceil(2)` of them), so that a
/// stride-2 convolution reads contiguous vectors. Rows and planes keep their places.
pub fn deinterleave(x: &[f32], g: Plane) -> Vec<f32> {
    assert_eq!(x.len(), g.len(), "padded size");
    let cols = g.cols();
    let even = cols.div_ceil(2);
    let mut out = vec![0.0f32; x.len()];
    for (src, dst) in x.chunks_exact(cols).zip(out.chunks_exact_mut(cols)) {
        for (i, &v) in src.iter().enumerate() {
            dst[if i % 2 == 0 { i / 2 } else { even + i / 2 }] = v;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pad_and_unpad_round_trip_and_the_border_is_zero() {
        let g = Plane::new(2, 3, 4, 5, 1);
        let x: Vec<f32> = (0..2 * 3 * 4 * 5).map(|i| i as f32 + 1.0).collect();
        let p = pad(&x, g);
        assert_eq!(p.len(), 2 * 3 * 6 * 7);
        assert_eq!(p[g.at(1, 2, 3, 4)], x[((3 + 2) * 4 + 3) * 5 + 4]);
        assert_eq!(
            p.iter().filter(|&&v| v == 0.0).count(),
            2 * 3 * (6 * 7 - 4 * 5),
            "only the border is zero"
        );
        assert_eq!(unpad(&p, g), x);
        let (q, h) = repad(&p, g, 2);
        assert_eq!(h.cols(), 9);
        assert_eq!(unpad(&q, h), x);
    }

    #[test]
    fn deinterleave_puts_even_columns_first() {
        let g = Plane::new(1, 1, 1, 3, 1);
        let x = pad(&[1.0, 2.0, 3.0], g);
        assert_eq!(x[5..10], [0.0, 1.0, 2.0, 3.0, 0.0]);
        let d = deinterleave(&x, g);
        assert_eq!(d[5..10], [0.0, 2.0, 0.0, 1.0, 3.0]);
    }
}
