//! The one error type of the reconstruction: every way input can be unusable, each a one-line message.

use thiserror::Error;

/// Why samples could not be turned into a shape. `Display` is one line meant for an operator.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ReconError {
    #[error("input holds no samples")]
    Empty,
    #[error("header has no `{0}` column (need x, y, h and value)")]
    MissingColumn(&'static str),
    #[error("header names column `{0}` twice")]
    DuplicateColumn(&'static str),
    #[error("line {line}: expected at least {expected} fields, found {found}")]
    ShortRow {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("line {line}: column `{column}` holds `{text}`, which is not a number")]
    BadNumber {
        line: usize,
        column: String,
        text: String,
    },
    #[error("line {line}: column `{column}` is not a finite number")]
    NotFinite { line: usize, column: String },
    #[error("sample {index}: {what} is not a finite number")]
    SampleNotFinite { index: usize, what: &'static str },
    #[error("sample {index}: coil height {h_m} m is outside 0..{max_m} m")]
    BadHeight { index: usize, h_m: f64, max_m: f64 },
    #[error("only {found} samples, need at least {needed}")]
    TooFewSamples { found: usize, needed: usize },
    #[error(
        "samples span {width_m:.2} m x {height_m:.2} m, more than the {max_m} m window allowed"
    )]
    WindowTooLarge {
        width_m: f64,
        height_m: f64,
        max_m: f64,
    },
    #[error("samples span no area (width {width_m:.3} m, height {height_m:.3} m)")]
    Degenerate { width_m: f64, height_m: f64 },
    #[error("grid of {nx} x {ny} cells exceeds the limit of {max_cells} cells; use a coarser cell")]
    GridTooLarge {
        nx: usize,
        ny: usize,
        max_cells: usize,
    },
    #[error("grid text row {line} has {found} cells, the first row has {expected}")]
    RaggedGrid {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("invalid configuration: {0}")]
    BadConfig(String),
}
