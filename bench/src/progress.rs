//! Progress bars of long stages.

use indicatif::{ProgressBar, ProgressStyle};

pub fn bar(len: usize, what: &str) -> ProgressBar {
    let b = ProgressBar::new(len as u64);
    b.set_style(
        ProgressStyle::with_template(&format!("{what:>12} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ETA {{eta}}"))
            .expect("template"),
    );
    b
}
