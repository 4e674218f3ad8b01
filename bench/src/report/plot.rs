//! Charts drawn by hand into PNGs (no plotting crate is needed for bars and lines): the
//! reliability plot of the pseudo-label audit and the line charts of sweeps.

use image::{Rgb, RgbImage};
use ufo::pseudo::audit::AuditReport;

use crate::report::png;

/// Error rate per uncertainty bin as bars, with the cell count written over each.
pub fn reliability_plot(report: &AuditReport) -> RgbImage {
    let (w, h, margin) = (520u32, 300u32, 40u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let bins = report.reliability.len() as u32;
    let bar_w = (w - 2 * margin) / bins;
    for (b, (_, cells, rate)) in report.reliability.iter().enumerate() {
        let Some(rate) = rate else { continue };
        let height = (rate * (h - 2 * margin) as f64) as u32;
        for x in 0..bar_w - 4 {
            for y in 0..height {
                img.put_pixel(margin + b as u32 * bar_w + x, h - margin - y, Rgb([200, 60, 60]));
            }
        }
        png::draw_text(
            &mut img,
            margin + b as u32 * bar_w,
            h - margin - height - 10,
            &format!("{}", cells),
            1,
            [0, 0, 0],
        );
    }
    for x in margin..w - margin {
        img.put_pixel(x, h - margin, Rgb([0, 0, 0]));
    }
    png::draw_text(
        &mut img,
        margin,
        8,
        "pseudo-label error rate per uncertainty bin (0 .. 1)",
        1,
        [0, 0, 0],
    );
    png::draw_text(&mut img, margin, h - margin + 10, "u = 0", 1, [0, 0, 0]);
    png::draw_text(&mut img, w - margin - 40, h - margin + 10, "u = 1", 1, [0, 0, 0]);
    if let Some(a) = report.uncertainty_auroc {
        png::draw_text(
            &mut img,
            margin,
            22,
            &format!("AUROC of u for errors: {a:.3}"),
            1,
            [0, 0, 0],
        );
    }
    img
}

/// One line of a chart: its legend, colour and a y per x position (gaps where `None`).
#[derive(Clone, Debug)]
pub struct Line {
    pub name: String,
    pub colour: [u8; 3],
    pub ys: Vec<Option<f64>>,
}

/// A line chart written by hand (no plotting crate is needed for this): y from 0 to 1, one
/// x position per axis value, a legend underneath.
pub fn plot(title: &str, xs: &[String], lines: &[Line]) -> RgbImage {
    let (w, h, left, top, plot_w, plot_h) = (640u32, 420u32, 60u32, 30u32, 540u32, 260u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    png::draw_text(&mut img, 10, 8, title, 1, [0, 0, 0]);
    let grey = Rgb([200, 200, 200]);
    for k in 0..=5 {
        let y = top + plot_h - k * plot_h / 5;
        for x in left..left + plot_w {
            img.put_pixel(x, y, grey);
        }
        png::draw_text(
            &mut img,
            10,
            y.saturating_sub(4),
            &format!("{:.1}", k as f64 / 5.0),
            1,
            [0, 0, 0],
        );
    }
    let n = xs.len().max(1);
    let xpos = |i: usize| {
        left + if n == 1 {
            plot_w / 2
        } else {
            i as u32 * plot_w / (n as u32 - 1)
        }
    };
    for (i, x) in xs.iter().enumerate() {
        png::draw_text(&mut img, xpos(i).saturating_sub(8), top + plot_h + 8, x, 1, [0, 0, 0]);
    }
    let ypos = |v: f64| top + plot_h - (v.clamp(0.0, 1.0) * plot_h as f64) as u32;
    for (li, Line { name, colour, ys }) in lines.iter().enumerate() {
        let pts: Vec<(u32, u32)> = ys
            .iter()
            .enumerate()
            .filter_map(|(i, v)| v.map(|v| (xpos(i), ypos(v))))
            .collect();
        for p in &pts {
            for dx in 0..5 {
                for dy in 0..5 {
                    img.put_pixel(
                        (p.0 + dx).saturating_sub(2).min(w - 1),
                        (p.1 + dy).saturating_sub(2).min(h - 1),
                        Rgb(*colour),
                    );
                }
            }
        }
        for seg in pts.windows(2) {
            let (a, b) = (seg[0], seg[1]);
            let steps = (b.0 as i64 - a.0 as i64)
                .abs()
                .max((b.1 as i64 - a.1 as i64).abs())
                .max(1);
            for s in 0..=steps {
                let x = a.0 as f64 + (b.0 as f64 - a.0 as f64) * s as f64 / steps as f64;
                let y = a.1 as f64 + (b.1 as f64 - a.1 as f64) * s as f64 / steps as f64;
                img.put_pixel(x as u32, y as u32, Rgb(*colour));
                img.put_pixel(x as u32, (y as u32 + 1).min(h - 1), Rgb(*colour));
            }
        }
        let ly = top + plot_h + 30 + li as u32 * 14;
        for x in left..left + 20 {
            img.put_pixel(x, ly + 3, Rgb(*colour));
        }
        png::draw_text(&mut img, left + 26, ly, name, 1, [0, 0, 0]);
    }
    img
}

/// A series of (x, y) points of a [`curves`] chart.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub colour: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

/// Curves over a shared x axis with y scaled to the data (loss curves): axes labelled at
/// their ends, a legend underneath.
pub fn curves(title: &str, x_label: &str, series: &[Series]) -> RgbImage {
    let (w, h, left, top, plot_w, plot_h) = (640u32, 380u32, 60u32, 30u32, 540u32, 260u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    png::draw_text(&mut img, 10, 8, title, 1, [0, 0, 0]);
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in pts {
        (x0, x1, y0, y1) = (x0.min(x), x1.max(x), y0.min(y), y1.max(y));
    }
    if !x0.is_finite() {
        return img;
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let y0 = y0.min(0.0).max(y0 - 0.05 * (y1 - y0));
    let grey = Rgb([210, 210, 210]);
    for k in 0..=4 {
        let y = top + plot_h - k * plot_h / 4;
        for x in left..left + plot_w {
            img.put_pixel(x, y, grey);
        }
        let v = y0 + (y1 - y0) * k as f64 / 4.0;
        png::draw_text(&mut img, 6, y.saturating_sub(4), &format!("{v:.2}"), 1, [0, 0, 0]);
    }
    png::draw_text(&mut img, left, top + plot_h + 6, &format!("{x0:.0}"), 1, [0, 0, 0]);
    let right = format!("{x1:.0} {x_label}");
    png::draw_text(
        &mut img,
        left + plot_w - 8 * right.len() as u32,
        top + plot_h + 6,
        &right,
        1,
        [0, 0, 0],
    );
    let px = |x: f64| left + ((x - x0) / (x1 - x0) * (plot_w - 1) as f64) as u32;
    let py = |y: f64| top + plot_h - ((y - y0) / (y1 - y0)).clamp(0.0, 1.0).mul_add(plot_h as f64, 0.0) as u32;
    for (si, s) in series.iter().enumerate() {
        let c = Rgb(s.colour);
        for seg in s.points.windows(2) {
            let (a, b) = ((px(seg[0].0), py(seg[0].1)), (px(seg[1].0), py(seg[1].1)));
            let steps = (b.0 as i64 - a.0 as i64)
                .abs()
                .max((b.1 as i64 - a.1 as i64).abs())
                .max(1);
            for k in 0..=steps {
                let x = a.0 as f64 + (b.0 as f64 - a.0 as f64) * k as f64 / steps as f64;
                let y = a.1 as f64 + (b.1 as f64 - a.1 as f64) * k as f64 / steps as f64;
                img.put_pixel((x as u32).min(w - 1), (y as u32).min(h - 1), c);
            }
        }
        if s.points.len() == 1 {
            let (x, y) = (px(s.points[0].0), py(s.points[0].1));
            img.put_pixel(x.min(w - 1), y.min(h - 1), c);
        }
        let ly = top + plot_h + 22 + si as u32 * 14;
        for x in left..left + 20 {
            img.put_pixel(x, ly + 3, c);
        }
        png::draw_text(&mut img, left + 26, ly, &s.name, 1, [0, 0, 0]);
    }
    img
}

/// The per-class IoU (%) of UFO in the paper's Table I (RELLIS-3D), class order.
pub const PAPER_UFO_IOU: [f64; 10] = [92.2, 0.9, 23.5, 50.7, 54.3, 4.6, 11.2, 39.8, 54.6, 26.5];

/// One series of a bar chart: its legend, colour and a value in [0, 1] per group (`None`: no bar).
#[derive(Clone, Debug)]
pub struct Bars {
    pub name: String,
    pub colour: [u8; 3],
    pub values: Vec<Option<f64>>,
}

/// Grouped bars from 0 to 1 (the per-class IoU chart): one group per label, one bar per series,
/// the value written over each bar, a legend underneath.
pub fn bar_chart(title: &str, groups: &[String], series: &[Bars]) -> RgbImage {
    let (left, top, plot_h) = (40u32, 30u32, 260u32);
    let n = series.len().max(1) as u32;
    let bar_w = 12u32;
    let group_w = n * bar_w + 14;
    let plot_w = group_w * groups.len().max(1) as u32;
    let (w, h) = (left + plot_w + 20, top + plot_h + 40 + 14 * series.len() as u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    png::draw_text(&mut img, 10, 8, title, 1, [0, 0, 0]);
    let grey = Rgb([215, 215, 215]);
    for k in 0..=4 {
        let y = top + plot_h - k * plot_h / 4;
        for x in left..left + plot_w {
            img.put_pixel(x, y, grey);
        }
        png::draw_text(&mut img, 4, y.saturating_sub(4), &format!("{}%", k * 25), 1, [0, 0, 0]);
    }
    for (g, label) in groups.iter().enumerate() {
        let x0 = left + g as u32 * group_w + 7;
        for (si, s) in series.iter().enumerate() {
            let Some(v) = s.values.get(g).copied().flatten() else {
                continue;
            };
            let height = (v.clamp(0.0, 1.0) * plot_h as f64).round() as u32;
            let x = x0 + si as u32 * bar_w;
            for dx in 0..bar_w - 2 {
                for dy in 0..height {
                    img.put_pixel(x + dx, top + plot_h - dy, Rgb(s.colour));
                }
            }
        }
        png::draw_text(&mut img, x0, top + plot_h + 6, label, 1, [0, 0, 0]);
    }
    for (si, s) in series.iter().enumerate() {
        let ly = top + plot_h + 24 + si as u32 * 14;
        for x in left..left + 20 {
            for dy in 0..6 {
                img.put_pixel(x, ly + dy, Rgb(s.colour));
            }
        }
        png::draw_text(&mut img, left + 26, ly, &s.name, 1, [0, 0, 0]);
    }
    img
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bar_reaches_its_height_and_stops_there() {
        let groups = vec!["a".to_string(), "b".to_string()];
        let series = [Bars {
            name: "s".into(),
            colour: [200, 0, 0],
            values: vec![Some(0.5), None],
        }];
        let img = bar_chart("t", &groups, &series);
        // Group 0, bar 0: x = 40 + 7; the plot's floor at y = 30 + 260; half height = 130 px.
        let red = |x: u32, y: u32| img.get_pixel(x, y).0 == [200, 0, 0];
        assert!(red(48, 290) && red(48, 161), "from the floor to half height");
        assert!(!red(48, 159), "and no higher");
        assert!(!(0..260).any(|dy| red(40 + 26 + 7 + 1, 290 - dy)), "no bar for None");
    }
}
