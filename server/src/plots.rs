//! What every figure needs, below both training (its curve) and evaluation (its envelopes):
//! plotters draws text with a TrueType font, the first of a few common system fonts found
//! (Debian's `fonts-dejavu-core` provides one); without any, figures are skipped with a clear
//! error.

use std::sync::OnceLock;

use plotters::prelude::*;

const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
];

/// Registers a system font with plotters once; Err says none was found.
pub fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = std::env::var("FAME_FONT").ok().into_iter().chain(FONT_CANDIDATES.iter().map(|s| s.to_string()));
        for p in path {
            if let Ok(bytes) = std::fs::read(&p) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return Ok(());
                }
            }
        }
        Err("no TrueType font found for the figures (install fonts-dejavu-core, or set FAME_FONT)".to_string())
    })
    .clone()
}
