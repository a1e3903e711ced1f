//! What a study shows a reader: `report.md` (its tables and claims) and the figures.

pub(crate) mod answers;
pub(crate) mod figures;
mod render;

pub(crate) use render::render;
