//! What the camera's image looks like beyond the geometry: the sun and the sky by elevation and
//! cloud cover, wet ground, each sequence's exposure and white balance, and the sensor (lens
//! vignetting in the shader; optical blur, shot and read noise here on the CPU, after the
//! render, so that they are applied in the order a camera applies them).
//!
//! Everything is a function of the scenario, the sequence and the frame: the same inputs give
//! the same image bit for bit.

use parry3d::math::Vector;
use rayon::prelude::*;

use crate::rng::{mix, mix_unincremented};
use crate::scenario::spec::{CameraSpec, ScenarioSpec, WeatherSpec};

/// The light of a scene and the lens: constant over a scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Look {
    /// Sun elevation above the horizon and azimuth from world x towards world y, degrees.
    pub sun_elevation_deg: f32,
    pub sun_azimuth_deg: f32,
    /// Sun shadows (shadow map).
    pub shadows: bool,
    /// Cloud cover in [0, 1].
    pub overcast: f32,
    /// Wet ground in [0, 1].
    pub wetness: f32,
    /// Share of light lost at the image corners.
    pub vignetting: f32,
    /// The sensor after the lens.
    pub sensor: SensorNoise,
}

/// Optical blur and noise of the sensor, applied to the rendered image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorNoise {
    /// Gaussian point spread, standard deviation in pixels (0: none).
    pub blur_px: f32,
    /// Shot noise: variance `shot^2 * v` at value v in [0, 1].
    pub shot: f32,
    /// Read noise: standard deviation in units of full scale.
    pub read: f32,
}

impl SensorNoise {
    /// No blur, no noise.
    pub const NONE: SensorNoise = SensorNoise {
        blur_px: 0.0,
        shot: 0.0,
        read: 0.0,
    };
}

/// One sequence's exposure: a gain per channel (exposure times white balance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exposure {
    pub gain_rgb: [f32; 3],
}

impl Exposure {
    /// Gain 1 on every channel.
    pub const NEUTRAL: Exposure = Exposure { gain_rgb: [1.0; 3] };

    /// Sequence `sequence`'s exposure in a scenario: `exposure_ev` plus a uniform draw in
    /// [-exposure_jitter_ev, +exposure_jitter_ev] stops, red and blue gains each 1 plus a
    /// uniform draw in [-white_balance_jitter, +white_balance_jitter].
    pub fn for_sequence(spec: &ScenarioSpec, sequence: u64) -> Exposure {
        let c = &spec.sensors.camera;
        let h = mix(mix(spec.world.seed, 0xE4B0), sequence);
        let signed = |k: u64| 2.0 * crate::rng::unit_f32(mix_unincremented(h, k)) - 1.0;
        let gain = (c.exposure_ev + c.exposure_jitter_ev * signed(1)).exp2();
        let (r, b) = (
            1.0 + c.white_balance_jitter * signed(2),
            1.0 + c.white_balance_jitter * signed(3),
        );
        Exposure {
            gain_rgb: [gain * r, gain, gain * b],
        }
    }
}

/// The colours a frame is lit with, derived from the [`Look`] (what the shader's uniform holds).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SkyLight {
    /// Unit vector towards the sun, world frame.
    pub sun_dir: Vector,
    /// Radiance of direct sun on a surface facing it (linear RGB, before exposure).
    pub sun_rgb: [f32; 3],
    /// Light from the whole sky on an upward surface.
    pub ambient_rgb: [f32; 3],
    /// Sky colour at the horizon (also the haze colour) and at the zenith.
    pub horizon_rgb: [f32; 3],
    pub zenith_rgb: [f32; 3],
    /// The auto-exposure's gain that brings the scene's light to that of a clear sky with the
    /// sun at 45 degrees (a camera's auto-exposure; the sequence's [`Exposure`] comes on top).
    pub auto_gain: f32,
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

fn smoothstep(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// The colour of a clear sky's sun (before its strength) and of its sky-dome light (before the
/// dome's strength), for a sun whose elevation has sine `sin_el`.
fn clear_light(sin_el: f32) -> ([f32; 3], [f32; 3]) {
    let high = smoothstep(0.0, 0.6, sin_el);
    (
        lerp3([1.0, 0.62, 0.36], [1.0, 0.96, 0.88], high),
        lerp3([0.30, 0.30, 0.34], [0.34, 0.36, 0.42], high),
    )
}

impl Look {
    /// The look a scenario asks for.
    pub fn from_spec(spec: &ScenarioSpec) -> Look {
        Look::from_fields(&spec.sensors.camera, &spec.weather)
    }

    /// The look of a camera's and the weather's fields.
    pub fn from_fields(c: &CameraSpec, weather: &WeatherSpec) -> Look {
        Look {
            sun_elevation_deg: c.sun_elevation_deg,
            sun_azimuth_deg: c.sun_azimuth_deg,
            shadows: c.shadows,
            overcast: weather.overcast,
            wetness: weather.wetness,
            vignetting: c.vignetting,
            sensor: SensorNoise {
                blur_px: c.blur_px,
                shot: c.shot_noise,
                read: c.read_noise,
            },
        }
    }

    /// Sun at `elevation_deg` and `azimuth_deg`, clear sky, dry ground, shadows on, and an ideal
    /// lens and sensor (no vignetting, blur or noise).
    pub fn clear(elevation_deg: f32, azimuth_deg: f32) -> Look {
        Look {
            sun_elevation_deg: elevation_deg,
            sun_azimuth_deg: azimuth_deg,
            shadows: true,
            overcast: 0.0,
            wetness: 0.0,
            vignetting: 0.0,
            sensor: SensorNoise::NONE,
        }
    }

    /// The sun's direction and the colours of sun and sky.
    pub fn sky_light(&self) -> SkyLight {
        let (el, az) = (self.sun_elevation_deg.to_radians(), self.sun_azimuth_deg.to_radians());
        let sun_dir = Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
        let (sin_el, o) = (el.sin().max(0.0), self.overcast.clamp(0.0, 1.0));
        // Low sun: its light crosses more air, loses blue and strength (warm, dim); the sky
        // around the horizon warms with it.
        let high = smoothstep(0.0, 0.6, sin_el);
        let (sun_clear, clear_ambient) = clear_light(sin_el);
        let sun_strength = 0.85 * (1.0 - o).powi(2);
        let sun_rgb = sun_clear.map(|v| v * sun_strength);
        let horizon_clear = lerp3([0.86, 0.72, 0.58], [0.78, 0.84, 0.90], high);
        let zenith_clear = lerp3([0.30, 0.38, 0.58], [0.32, 0.52, 0.82], high);
        let grey = 0.55 + 0.25 * sin_el;
        let horizon_rgb = lerp3(horizon_clear, [grey, grey * 1.01, grey * 1.03], o);
        let zenith_rgb = lerp3(zenith_clear, [grey * 0.9, grey * 0.92, grey * 0.95], o);
        // Light from the sky dome: bluish under a clear sky, grey and stronger under cloud (the
        // sun's light scattered), weaker with a low sun.
        let dome = |sin_el: f32| 0.6 + 0.4 * sin_el.sqrt();
        let ambient_rgb = lerp3(clear_ambient, [0.62, 0.63, 0.65], o).map(|v| v * dome(sin_el));
        let light = |sun: [f32; 3], ambient: [f32; 3], sin_el: f32| luminance(ambient) + luminance(sun) * sin_el;
        // The reference: a clear sky with the sun 45 degrees high.
        let reference = {
            let s45 = std::f32::consts::FRAC_1_SQRT_2;
            let (sun, ambient) = clear_light(s45);
            light(sun.map(|v| v * 0.85), ambient.map(|v| v * dome(s45)), s45)
        };
        let auto_gain = (reference / light(sun_rgb, ambient_rgb, sin_el).max(1e-3)).clamp(0.25, 4.0);
        SkyLight {
            sun_dir,
            sun_rgb,
            ambient_rgb,
            horizon_rgb,
            zenith_rgb,
            auto_gain,
        }
    }
}

impl Default for Look {
    /// The scenario defaults.
    fn default() -> Look {
        Look::from_fields(&CameraSpec::default(), &WeatherSpec::default())
    }
}

/// Blurs `rgb` (8 bits a channel, `w` x `h`) with a Gaussian of `noise.blur_px` and adds shot
/// and read noise drawn from `seed`, in place.
///
/// The Gaussian is separable (a horizontal then a vertical pass of 2 * ceil(2 sigma) + 1 taps,
/// normalised, clamped at the edges). Each pixel and channel gets its own standard normal draw:
/// 12 bits of a hash of (seed, index) pick one of 4,096 quantiles of the normal distribution
/// (a table made once, scaled to unit variance), 5 draws per 64-bit hash. Written by hand: a
/// few lines that must give the same image on every platform, and a crate's generator would
/// cost more than the render's shading.
pub fn develop(rgb: &mut [u8], w: usize, h: usize, noise: &SensorNoise, seed: u64) {
    develop_with(rgb, w, h, noise, seed, &mut Vec::new());
}

/// [`develop`] with a scratch buffer kept between frames (fresh pages of a new buffer cost
/// more than the blur itself). Rows are done in parallel (rayon); each value's result depends
/// on its neighbours and its index alone, so the image is the same on any number of threads.
pub fn develop_with(rgb: &mut [u8], w: usize, h: usize, noise: &SensorNoise, seed: u64, scratch: &mut Vec<f32>) {
    debug_assert_eq!(rgb.len(), w * h * 3);
    if w == 0 || h == 0 || (noise.blur_px <= 0.0 && noise.shot <= 0.0 && noise.read <= 0.0) {
        return;
    }
    let row = 3 * w;
    let kernel = gaussian_kernel(noise.blur_px);
    let r = kernel.len() / 2;
    // Horizontal pass into `scratch` (edge pixels repeated).
    scratch.resize(rgb.len(), 0.0);
    scratch
        .par_chunks_mut(row)
        .zip(rgb.par_chunks(row))
        .for_each(|(dst, src)| {
            let edge = |x: usize, d: &mut [f32]| {
                for c in 0..3 {
                    d[c] = kernel
                        .iter()
                        .enumerate()
                        .map(|(t, &k)| k * src[3 * (x + t).saturating_sub(r).min(w - 1) + c] as f32)
                        .sum();
                }
            };
            if w <= 2 * r {
                for (x, d) in dst.chunks_exact_mut(3).enumerate() {
                    edge(x, d);
                }
                return;
            }
            // The interior: one plain convolution of the row's values at strides of 3.
            let (lo, hi) = (3 * r, row - 3 * r);
            dst[lo..hi].fill(0.0);
            for (t, &k) in kernel.iter().enumerate() {
                for (d, &s) in dst[lo..hi].iter_mut().zip(&src[3 * t..3 * t + hi - lo]) {
                    *d += k * s as f32;
                }
            }
            for x in (0..r).chain(w - r..w) {
                edge(x, &mut dst[3 * x..3 * x + 3]);
            }
        });
    // Vertical pass, noise and quantisation, row by row.
    let (shot2, read2) = (noise.shot * noise.shot, noise.read * noise.read);
    let noisy = shot2 > 0.0 || read2 > 0.0;
    // The noise's standard deviation in 8-bit units, by the value rounded to 8 bits.
    let std: [f32; 256] = std::array::from_fn(|b| 255.0 * (read2 + shot2 * b as f32 / 255.0).sqrt());
    let table = normal_quantiles();
    let tmp: &[f32] = scratch;
    rgb.par_chunks_mut(row)
        .enumerate()
        .for_each_init(Vec::new, |column, (y, out)| {
            column.clear();
            column.resize(row, 0.0f32);
            for (t, &k) in kernel.iter().enumerate() {
                let sy = (y + t).saturating_sub(r).min(h - 1);
                for (d, &p) in column.iter_mut().zip(&tmp[sy * row..(sy + 1) * row]) {
                    *d += k * p;
                }
            }
            if noisy {
                // Value i draws 12 bits of the hash of i / 5: one hash per group of five.
                let mut j = 0;
                while j < row {
                    let i = y * row + j;
                    let (hv, first) = (mix_unincremented(seed, (i / 5) as u64), i % 5);
                    let n = (5 - first).min(row - j);
                    for (s, x) in column[j..j + n].iter_mut().enumerate() {
                        let g = table[((hv >> (12 * (first + s))) & 0xfff) as usize];
                        *x += std[(x.max(0.0) as usize).min(255)] * g;
                    }
                    j += n;
                }
            }
            for (o, &x) in out.iter_mut().zip(column.iter()) {
                *o = (x + 0.5).clamp(0.0, 255.0) as u8;
            }
        });
}

/// The normalised taps of a Gaussian of `sigma` pixels, 2 * ceil(2 sigma) + 1 of them (one
/// tap of weight 1 for sigma 0).
fn gaussian_kernel(sigma: f32) -> Vec<f32> {
    if sigma <= 0.0 {
        return vec![1.0];
    }
    let r = (2.0 * sigma).ceil() as i32;
    let k: Vec<f32> = (-r..=r)
        .map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let s: f32 = k.iter().sum();
    k.into_iter().map(|x| x / s).collect()
}

/// 4,096 quantiles of the standard normal distribution, at (k + 1/2) / 4096, scaled to unit
/// variance (Acklam's rational approximation of the inverse CDF, relative error below 1e-9).
fn normal_quantiles() -> &'static [f32; 4096] {
    static TABLE: std::sync::OnceLock<[f32; 4096]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        const A: [f64; 6] = [
            -3.969683028665376e+01,
            2.209460984245205e+02,
            -2.759285104469687e+02,
            1.38357751867269e+02,
            -3.066479806614716e+01,
            2.506628277459239e+00,
        ];
        const B: [f64; 5] = [
            -5.447609879822406e+01,
            1.615858368580409e+02,
            -1.556989798598866e+02,
            6.680131188771972e+01,
            -1.328068155288572e+01,
        ];
        const C: [f64; 6] = [
            -7.784894002430293e-03,
            -3.223964580411365e-01,
            -2.400758277161838e+00,
            -2.549732539343734e+00,
            4.374664141464968e+00,
            2.938163982698783e+00,
        ];
        const D: [f64; 4] = [
            7.784695709041462e-03,
            3.224671290700398e-01,
            2.445134137142996e+00,
            3.754408661907416e+00,
        ];
        let tail = |q: f64| {
            (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
                / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
        };
        let inverse = |p: f64| {
            if p < 0.02425 {
                tail((-2.0 * p.ln()).sqrt())
            } else if p > 1.0 - 0.02425 {
                -tail((-2.0 * (1.0 - p).ln()).sqrt())
            } else {
                let q = p - 0.5;
                let r = q * q;
                (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
                    / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
            }
        };
        let q: Vec<f64> = (0..4096).map(|k| inverse((k as f64 + 0.5) / 4096.0)).collect();
        let scale = 1.0 / (q.iter().map(|x| x * x).sum::<f64>() / 4096.0).sqrt();
        std::array::from_fn(|k| (q[k] * scale) as f32)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_has_the_variance_of_the_model() {
        // A flat grey image of value 0.5: the noise's variance must be read^2 + shot^2 * 0.5
        // (in units of full scale), its mean zero.
        let (w, h) = (200, 100);
        let mut img = vec![128u8; w * h * 3];
        let noise = SensorNoise {
            blur_px: 0.0,
            shot: 0.06,
            read: 0.02,
        };
        develop(&mut img, w, h, &noise, 9);
        let v = 128.0 / 255.0;
        let n = img.len() as f64;
        let mean = img.iter().map(|&b| b as f64 / 255.0).sum::<f64>() / n;
        let var = img.iter().map(|&b| (b as f64 / 255.0 - mean).powi(2)).sum::<f64>() / n;
        let want = (0.02f64 * 0.02 + 0.06 * 0.06 * v) + 1.0 / (12.0 * 255.0 * 255.0);
        assert!((mean - v).abs() < 1e-3, "mean {mean} vs {v}");
        assert!((var / want - 1.0).abs() < 0.05, "variance {var} vs {want}");
    }

    #[test]
    fn blur_spreads_a_point_as_its_gaussian_and_keeps_the_light() {
        let (w, h) = (21, 21);
        let mut img = vec![0u8; w * h * 3];
        img[(10 * w + 10) * 3] = 255;
        let noise = SensorNoise {
            blur_px: 1.0,
            shot: 0.0,
            read: 0.0,
        };
        develop(&mut img, w, h, &noise, 0);
        let at = |x: usize, y: usize| img[(y * w + x) * 3] as f32;
        // Separable Gaussian of sigma 1 (5 taps, normalised): centre 0.40262^2, next 0.40262 *
        // 0.24420 (weights e^0, e^-1/2, e^-2 over their sum 2.48373).
        let (c, n) = (0.40262f32, 0.24420f32);
        assert!((at(10, 10) - 255.0 * c * c).abs() <= 1.0, "centre {}", at(10, 10));
        assert!((at(11, 10) - 255.0 * c * n).abs() <= 1.0, "neighbour {}", at(11, 10));
        assert_eq!(at(10, 11), at(11, 10));
        let total: f32 = (0..w * h).map(|i| img[i * 3] as f32).sum();
        assert!((total - 255.0).abs() < 8.0, "light kept: {total}");
        assert!(img.chunks(3).all(|p| p[1] == 0 && p[2] == 0));
    }

    #[test]
    fn exposure_is_per_sequence_within_its_range_and_reproducible() {
        let mut spec = crate::Scenario::embedded_default().spec;
        spec.sensors.camera.exposure_ev = 0.5;
        spec.sensors.camera.exposure_jitter_ev = 0.5;
        spec.sensors.camera.white_balance_jitter = 0.1;
        let all: Vec<Exposure> = (0..20).map(|s| Exposure::for_sequence(&spec, s)).collect();
        for e in &all {
            let g = e.gain_rgb[1];
            assert!((1.0..=2.0).contains(&g), "gain {g} within 2^[0, 1]");
            assert!((0.9..=1.1).contains(&(e.gain_rgb[0] / g)));
            assert!((0.9..=1.1).contains(&(e.gain_rgb[2] / g)));
        }
        assert!(all.windows(2).any(|p| p[0] != p[1]), "sequences differ");
        assert_eq!(all[3], Exposure::for_sequence(&spec, 3));
        spec.sensors.camera.exposure_jitter_ev = 0.0;
        spec.sensors.camera.white_balance_jitter = 0.0;
        let g = 0.5f32.exp2();
        assert_eq!(Exposure::for_sequence(&spec, 4).gain_rgb, [g, g, g]);
    }

    #[test]
    fn overcast_removes_the_sun_and_auto_exposure_evens_the_light() {
        let clear = Look::clear(45.0, 0.0).sky_light();
        assert!(
            (clear.auto_gain - 1.0).abs() < 1e-4,
            "the reference: {}",
            clear.auto_gain
        );
        let dull = Look {
            overcast: 1.0,
            ..Look::clear(45.0, 0.0)
        }
        .sky_light();
        assert_eq!(dull.sun_rgb, [0.0; 3]);
        let low = Look::clear(10.0, 0.0).sky_light();
        assert!(low.auto_gain > 1.0, "a low sun is brightened: {}", low.auto_gain);
        assert!(
            low.sun_rgb[2] / low.sun_rgb[0] < clear.sun_rgb[2] / clear.sun_rgb[0],
            "and warmer"
        );
        assert!((clear.sun_dir.length() - 1.0).abs() < 1e-6 && (clear.sun_dir.z - 0.5f32.sqrt()).abs() < 1e-6);
    }
}
