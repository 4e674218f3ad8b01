//! `ufo`: the UFO pipeline (pseudo-labels with uncertainty, fusion network, training, metrics).
//! Not built yet: see issues 5-7. The crate exists so that the dependency direction
//! `bench -> ufo -> sim` is fixed from the start.
