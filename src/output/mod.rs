//! What a replay writes: the staged all-or-nothing output directory, the
//! trajectory CSV, the figures and the overlay video, in one colour scheme.

pub mod figures;
pub mod overlay;
pub mod replay;
pub mod staged;
pub mod style;
pub mod trajectory;
