//! Progress bars of long stages, all in one [`MultiProgress`]: the trainings of a run draw
//! their bars side by side.

use std::sync::LazyLock;

use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

static BARS: LazyLock<MultiProgress> = LazyLock::new(MultiProgress::new);

pub fn bar(len: usize, what: &str) -> ProgressBar {
    let b = BARS.add(ProgressBar::new(len as u64));
    b.set_style(
        ProgressStyle::with_template(&format!("{what:>12} [{{bar:30}}] {{pos}}/{{len}} {{msg}} ETA {{eta}}"))
            .expect("template"),
    );
    b
}

/// A line on stderr above the bars (printed as it is where no bar is drawn, as in a log).
pub fn line(text: &str) {
    BARS.suspend(|| eprintln!("{text}"));
}
