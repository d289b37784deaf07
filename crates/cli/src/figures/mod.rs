//! Figures as standalone SVG, drawn with plotters' SVG backend: scenes (history, truth,
//! predicted modes, impact arrows) and training curves.

pub mod curves;
pub mod scene;

/// The colour of impact arrows (their heads are the only shapes filled with it, so a reader
/// can count arrows in the SVG).
pub const ARROW_RGB: (u8, u8, u8) = (214, 39, 40);

/// Turns a plotting error into the CLI's message type.
pub fn plot_err<E: std::fmt::Display>(e: E) -> String {
    format!("drawing the figure: {e}")
}
