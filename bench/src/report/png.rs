//! PNG output: class maps in the paper's palette, shaded height maps, legends. Every file is
//! written to a temporary name and renamed, so no half-written image is left behind.

use std::path::Path;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use sim::Class;

/// Writes an image atomically (temporary file in the same folder, then rename).
pub fn save_atomic(img: &RgbImage, path: &Path) -> Result<()> {
    sim::fs::write_atomic_with(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(std::io::Error::other)
    })
    .with_context(|| format!("writing {}", path.display()))
}

/// Writes text atomically.
pub fn write_atomic(path: &Path, text: &str) -> Result<()> {
    sim::fs::write_atomic(path, text.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// A BEV grid as an image seen from above, forward up: pixel (x, y) shows cell
/// (rows - 1 - y, cols - 1 - x), coloured by `colour(cell index)`.
pub fn bev_map(grid: &sim::BevGrid, colour: impl Fn(usize) -> [u8; 3]) -> RgbImage {
    let (rows, cols) = (grid.rows() as u32, grid.cols() as u32);
    RgbImage::from_fn(cols, rows, |x, y| {
        Rgb(colour(((rows - 1 - y) * cols + (cols - 1 - x)) as usize))
    })
}

/// Classes per cell in the paper's palette (white where unknown).
pub fn bev_classes(grid: &sim::BevGrid, values: &[u8]) -> RgbImage {
    bev_map(grid, |i| {
        Class::from_index(values[i]).map_or([255, 255, 255], |c| c.color_rgb8())
    })
}

/// Green where `labels` agrees with `truth`, red where not, white where either is unknown.
pub fn bev_errors(grid: &sim::BevGrid, labels: &[u8], truth: &[u8]) -> RgbImage {
    bev_map(grid, |i| {
        let (l, t) = (labels[i], truth[i]);
        if l == sim::UNKNOWN_LABEL || t == sim::UNKNOWN_LABEL {
            [255, 255, 255]
        } else if l == t {
            [40, 160, 40]
        } else {
            [220, 30, 30]
        }
    })
}

/// Images of the same height in a row, 10 white pixels apart.
pub fn side_by_side(images: &[RgbImage]) -> RgbImage {
    let h = images.iter().map(|i| i.height()).max().unwrap_or(0);
    let w = images.iter().map(|i| i.width()).sum::<u32>() + 10 * images.len().saturating_sub(1) as u32;
    let mut out = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let mut x = 0;
    for img in images {
        image::imageops::replace(&mut out, img, x as i64, 0);
        x += img.width() + 10;
    }
    out
}

/// Draws `text` with the 8x8 bitmap font at (x, y), scaled by `scale`.
pub fn draw_text(img: &mut RgbImage, x: u32, y: u32, text: &str, scale: u32, color: [u8; 3]) {
    use font8x8::UnicodeFonts;
    for (k, ch) in text.chars().enumerate() {
        let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
            continue;
        };
        for (gy, bits) in glyph.iter().enumerate() {
            for gx in 0..8 {
                if bits & (1 << gx) == 0 {
                    continue;
                }
                for sy in 0..scale {
                    for sx in 0..scale {
                        let px = x + (k as u32 * 8 + gx) * scale + sx;
                        let py = y + gy as u32 * scale + sy;
                        if px < img.width() && py < img.height() {
                            img.put_pixel(px, py, Rgb(color));
                        }
                    }
                }
            }
        }
    }
}

/// Appends a legend strip below `img`: one swatch and name per entry.
pub fn with_legend(img: &RgbImage, entries: &[([u8; 3], String)], title: &str) -> RgbImage {
    let scale = (img.width() / 640).clamp(1, 3);
    let line = 12 * scale;
    let per_row = ((img.width() / (110 * scale)).max(1)) as usize;
    let rows = entries.len().div_ceil(per_row) as u32;
    let strip = line * (rows + 2);
    let mut out = RgbImage::from_pixel(img.width(), img.height() + strip, Rgb([255, 255, 255]));
    image::imageops::replace(&mut out, img, 0, 0);
    let y0 = img.height() + line / 2;
    draw_text(&mut out, 4 * scale, y0, title, scale, [0, 0, 0]);
    for (k, (color, name)) in entries.iter().enumerate() {
        let (col, row) = ((k % per_row) as u32, (k / per_row) as u32);
        let x = 4 * scale + col * 110 * scale;
        let y = y0 + line * (row + 1);
        for dy in 0..8 * scale {
            for dx in 0..10 * scale {
                // A dark frame so that white-ish swatches show.
                let edge = dx == 0 || dy == 0 || dx == 10 * scale - 1 || dy == 8 * scale - 1;
                out.put_pixel(x + dx, y + dy, Rgb(if edge { [60, 60, 60] } else { *color }));
            }
        }
        draw_text(&mut out, x + 13 * scale, y, name, scale, [0, 0, 0]);
    }
    out
}

/// Legend entries for every class, in the paper's palette.
pub fn class_legend() -> Vec<([u8; 3], String)> {
    Class::ALL
        .iter()
        .map(|c| (c.color_rgb8(), c.name().to_string()))
        .collect()
}

/// A sample grid (row-major, `nx` wide, y up) drawn north-up: image row 0 is the largest y.
/// `step` subsamples large grids.
pub fn grid_image(nx: usize, ny: usize, step: usize, pixel: impl Fn(usize) -> [u8; 3] + Sync) -> RgbImage {
    let (w, h) = (nx.div_ceil(step), ny.div_ceil(step));
    let mut img = RgbImage::new(w as u32, h as u32);
    for py in 0..h {
        let iy = (ny - 1).saturating_sub(py * step);
        for px in 0..w {
            let ix = (px * step).min(nx - 1);
            img.put_pixel(px as u32, py as u32, Rgb(pixel(iy * nx + ix)));
        }
    }
    img
}

/// Hillshade of a height grid (sun from the north-west, 45 degrees up), tinted by height.
pub fn shaded_heights(heights: &[f32], nx: usize, ny: usize, cell_m: f32, step: usize) -> (RgbImage, f32, f32) {
    let (lo, hi) = heights
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &h| (a.min(h), b.max(h)));
    let span = (hi - lo).max(1e-3);
    let sun = {
        let (az, el) = (135f32.to_radians(), 45f32.to_radians());
        [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()]
    };
    let img = grid_image(nx, ny, step, |i| {
        let (ix, iy) = (i % nx, i / nx);
        let h = |x: usize, y: usize| heights[y * nx + x];
        let (x0, x1) = (ix.saturating_sub(1), (ix + 1).min(nx - 1));
        let (y0, y1) = (iy.saturating_sub(1), (iy + 1).min(ny - 1));
        let dzdx = (h(x1, iy) - h(x0, iy)) / ((x1 - x0).max(1) as f32 * cell_m);
        let dzdy = (h(ix, y1) - h(ix, y0)) / ((y1 - y0).max(1) as f32 * cell_m);
        let n = [-dzdx, -dzdy, 1.0];
        let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
        let shade = ((n[0] * sun[0] + n[1] * sun[1] + n[2] * sun[2]) / len).clamp(0.0, 1.0);
        let t = (heights[i] - lo) / span;
        // Low green-brown to high pale: a simple hypsometric tint.
        let tint = [90.0 + 150.0 * t, 120.0 + 110.0 * t, 70.0 + 160.0 * t];
        let k = 0.35 + 0.65 * shade;
        [(tint[0] * k) as u8, (tint[1] * k) as u8, (tint[2] * k) as u8]
    });
    (img, lo, hi)
}

/// A perceptual rainbow (turbo-like) for depth maps, `t` in [0, 1].
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.136 + t * (4.615 + t * (-42.66 + t * (132.13 + t * (-152.95 + t * 59.29))));
    let g = 0.091 + t * (2.194 + t * (4.843 + t * (-14.19 + t * (4.28 + t * 2.83))));
    let b = 0.107 + t * (12.64 + t * (-60.58 + t * (110.36 + t * (-89.90 + t * 27.35))));
    [
        (r.clamp(0.0, 1.0) * 255.0) as u8,
        (g.clamp(0.0, 1.0) * 255.0) as u8,
        (b.clamp(0.0, 1.0) * 255.0) as u8,
    ]
}
