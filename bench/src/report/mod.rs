//! What a person reads: PNG maps and charts, Markdown tables.

pub mod console;
pub mod foxglove;
pub mod html;
pub mod npy;
pub mod plot;
pub mod png;
pub mod table;

pub use table::{Latency, latency, pct};
