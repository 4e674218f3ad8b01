//! The stages of the harness, in the order a run takes them: simulate, segment and
//! pseudo-label, load a split with its image features, train, predict and score; and the two
//! compositions of them, [`run`] (Table I) and [`ablate`] (Tables II and III).

pub mod ablate;
pub mod methods;
pub mod predict;
pub mod pseudo;
pub mod recordings;
pub mod run;
pub mod segmenter;
pub mod simulate;
pub mod split;
pub mod train;
pub mod workers;
