//! Wall time per engine op, when `UFO_ENGINE_PROFILE` is set: a development aid to see where a
//! training step goes (`take()` returns and clears the table).

use std::collections::BTreeMap;
use std::sync::{Mutex, OnceLock};
use std::time::Instant;

fn enabled() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var_os("UFO_ENGINE_PROFILE").is_some())
}

fn table() -> &'static Mutex<BTreeMap<String, (usize, f64)>> {
    static T: OnceLock<Mutex<BTreeMap<String, (usize, f64)>>> = OnceLock::new();
    T.get_or_init(|| Mutex::new(BTreeMap::new()))
}

/// Times `f` under `name` (when profiling).
pub fn time<R>(name: impl FnOnce() -> String, f: impl FnOnce() -> R) -> R {
    if !enabled() {
        return f();
    }
    let t = Instant::now();
    let r = f();
    let s = t.elapsed().as_secs_f64();
    let mut tab = table().lock().expect("profile table");
    let e = tab.entry(name()).or_insert((0, 0.0));
    e.0 += 1;
    e.1 += s;
    r
}

/// Times its own life under a name (when profiling).
pub struct Timer(Option<(String, Instant)>);

impl Timer {
    pub fn new(name: impl FnOnce() -> String) -> Timer {
        Timer(enabled().then(|| (name(), Instant::now())))
    }
}

impl Drop for Timer {
    fn drop(&mut self) {
        if let Some((name, t)) = self.0.take() {
            let s = t.elapsed().as_secs_f64();
            let mut tab = table().lock().expect("profile table");
            let e = tab.entry(name).or_insert((0, 0.0));
            e.0 += 1;
            e.1 += s;
        }
    }
}

/// The table so far as lines `name: calls, ms`, sorted by time; clears it.
pub fn take() -> String {
    let mut tab = table().lock().expect("profile table");
    let mut rows: Vec<(String, (usize, f64))> = std::mem::take(&mut *tab).into_iter().collect();
    rows.sort_by(|a, b| b.1.1.total_cmp(&a.1.1));
    rows.iter()
        .map(|(k, (n, s))| format!("{:>9.1} ms {:>5} x  {k}\n", s * 1e3, n))
        .collect()
}
