//! The report's pictures and its self-contained HTML copy: `report.md` embeds the PNGs a run
//! wrote next to it; `report.html` is the same Markdown rendered (pulldown-cmark) with every
//! image inlined as a data URI, one file to open in a browser or to mail.

use std::path::Path;

use anyhow::{Context, Result};
use base64::Engine;
use sim::Class;

use crate::pipeline::methods::MethodResult;
use crate::pipeline::pseudo::SequenceAudit;
use crate::report::plot::{Bars, PAPER_UFO_IOU, bar_chart};
use crate::report::png;

/// Prediction strips embedded per method (the first seed's first frames).
const STRIPS: usize = 3;

/// Writes `class_iou.png` (per-class IoU of every method against pseudo and exact truth, beside
/// the paper's Table I) and returns the report's "Pictures" section, which embeds it, the loss
/// curves, the pseudo-labels' reliability plots and a few prediction strips.
pub fn pictures(out: &Path, methods: &[MethodResult], audit: &[SequenceAudit]) -> Result<String> {
    let groups: Vec<String> = (0..Class::COUNT)
        .map(|k| Class::from_index(k as u8).map_or("?", |c| c.name()).to_string())
        .collect();
    let palette = [[31, 119, 180], [174, 199, 232], [255, 127, 14], [255, 187, 120]];
    let mut series = vec![Bars {
        name: "paper, UFO on RELLIS-3D (Table I)".into(),
        colour: [110, 110, 110],
        values: PAPER_UFO_IOU.iter().map(|v| Some(v / 100.0)).collect(),
    }];
    for (mi, m) in methods.iter().enumerate() {
        for (ti, (truth, row)) in [("pseudo truth", &m.pseudo), ("exact truth", &m.exact_observed)]
            .into_iter()
            .enumerate()
        {
            series.push(Bars {
                name: format!("{} vs {truth} (mean over seeds)", m.method),
                colour: palette[(2 * mi + ti) % palette.len()],
                values: row.iou.iter().map(|s| s.mean).collect(),
            });
        }
    }
    let chart = bar_chart("per-class IoU on the observed cells", &groups, &series);
    png::save_atomic(&chart, &out.join("class_iou.png"))?;
    let mut md = String::from("\n## Pictures\n\n![Per-class IoU against the paper's Table I](class_iou.png)\n\n");
    for m in methods {
        let Some(first) = m.seeds.first() else { continue };
        let loss = format!("models/{}/seed-{}/loss.png", m.method, first.seed);
        if out.join(&loss).exists() {
            md.push_str(&format!("![{} loss curve, seed {}]({loss})\n", m.method, first.seed));
        }
    }
    md.push('\n');
    for a in audit.iter().filter(|a| a.sequence.starts_with("eval")) {
        let plot = format!("pseudo/{}/reliability.png", a.sequence);
        if out.join(&plot).exists() {
            md.push_str(&format!("![Pseudo-label reliability, {}]({plot})\n", a.sequence));
        }
    }
    md.push('\n');
    for m in methods {
        let Some(first) = m.seeds.first() else { continue };
        let dir = format!("predictions/{}/seed-{}", m.method, first.seed);
        let mut strips: Vec<String> = std::fs::read_dir(out.join(&dir))
            .map(|entries| {
                entries
                    .filter_map(|e| e.ok())
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .filter(|n| n.ends_with(".png"))
                    .collect()
            })
            .unwrap_or_default();
        strips.sort();
        for name in strips.iter().take(STRIPS) {
            md.push_str(&format!("![{} {name}]({dir}/{name})\n\n", m.method));
        }
    }
    Ok(md)
}

/// Every Markdown image `![alt](path)` of `md` with a relative PNG path under `base` replaced by
/// the file as a data URI; others are left as they are.
pub fn inline_images(md: &str, base: &Path) -> Result<String> {
    let mut out = String::with_capacity(md.len());
    let mut rest = md;
    while let Some(start) = rest.find("![") {
        out.push_str(&rest[..start]);
        let tail = &rest[start..];
        let Some(close) = tail.find("](") else {
            out.push_str(tail);
            return Ok(out);
        };
        let Some(end) = tail[close + 2..].find(')') else {
            out.push_str(tail);
            return Ok(out);
        };
        let path = &tail[close + 2..close + 2 + end];
        out.push_str(&tail[..close + 2]);
        if path.ends_with(".png") && !path.contains("://") && !path.starts_with('/') {
            let file = base.join(path);
            let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
            out.push_str("data:image/png;base64,");
            out.push_str(&base64::engine::general_purpose::STANDARD.encode(bytes));
        } else {
            out.push_str(path);
        }
        out.push(')');
        rest = &tail[close + 2 + end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// Renders the report's Markdown as one self-contained HTML page (images inlined).
pub fn write_html(md: &str, base: &Path, dest: &Path, title: &str) -> Result<()> {
    let inlined = inline_images(md, base)?;
    let mut options = pulldown_cmark::Options::empty();
    options.insert(pulldown_cmark::Options::ENABLE_TABLES);
    let parser = pulldown_cmark::Parser::new_ext(&inlined, options);
    let mut body = String::new();
    pulldown_cmark::html::push_html(&mut body, parser);
    let page = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>\n\
         body {{ font-family: sans-serif; max-width: 1200px; margin: 2em auto; padding: 0 1em; color: #222; }}\n\
         table {{ border-collapse: collapse; margin: 1em 0; font-size: 0.9em; }}\n\
         th, td {{ border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; }}\n\
         th {{ background: #f2f2f2; }}\n img {{ max-width: 100%; margin: 0.5em 0.5em 0.5em 0; border: 1px solid #eee; }}\n\
         code {{ background: #f6f6f6; padding: 0 0.2em; }}\n</style>\n</head>\n<body>\n{body}</body>\n</html>\n",
        title.replace('&', "&amp;").replace('<', "&lt;")
    );
    png::write_atomic(dest, &page)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_images_are_inlined_and_the_page_renders_tables() {
        let dir = crate::scratch("html");
        std::fs::create_dir_all(dir.join("sub")).expect("mkdir");
        std::fs::write(dir.join("sub/a.png"), b"\x89PNG-bytes").expect("png");
        let md = "# T\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n![x](sub/a.png) and ![y](http://e/x.png) ![z](missing\n";
        let inlined = inline_images(md, &dir).expect("inline");
        let expected = format!(
            "![x](data:image/png;base64,{})",
            base64::engine::general_purpose::STANDARD.encode(b"\x89PNG-bytes")
        );
        assert!(inlined.contains(&expected), "{inlined}");
        assert!(inlined.contains("![y](http://e/x.png)"), "remote images stay");
        assert!(inlined.ends_with("![z](missing\n"), "an unclosed link stays");
        assert!(
            inline_images("![m](gone.png)", &dir).is_err(),
            "a missing picture is an error"
        );
        write_html(
            md.split("![z]").next().unwrap_or(md),
            &dir,
            &dir.join("r.html"),
            "R <1>",
        )
        .expect("html");
        let page = std::fs::read_to_string(dir.join("r.html")).expect("page");
        assert!(page.contains("<table>") && page.contains("<td>2</td>"), "{page}");
        assert!(page.contains("<img src=\"data:image/png;base64,"), "{page}");
        assert!(page.contains("<title>R &lt;1></title>"));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
