//! The font that figures are drawn with, bundled in the crate (DejaVu Sans, see
//! `stages/assets/fonts/LICENSE.txt`), so that a figure is the same, byte for byte, on every
//! machine whatever fonts it has installed. plotters renders it through its `ab_glyph` feature;
//! its `ttf` feature, which asks the system for fonts, is deliberately not enabled.

use std::sync::Once;

use plotters::style::{register_font, FontStyle};

/// DejaVu Sans 2.37, unmodified.
static DEJAVU_SANS: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// The families figures may name; all of them are drawn with the bundled font.
pub const FAMILIES: [&str; 3] = ["sans-serif", "serif", "monospace"];

/// Registers the bundled font with plotters under every name in [`FAMILIES`]. Call it before
/// drawing any text; calls after the first do nothing.
pub fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        for family in FAMILIES {
            let registered = register_font(family, FontStyle::Normal, DEJAVU_SANS).is_ok();
            assert!(registered, "the bundled font does not parse: this is a bug in pipeline");
        }
    });
}

#[cfg(test)]
mod tests {
    use plotters::style::{FontDesc, IntoFont};

    #[test]
    fn every_family_lays_out_text_with_the_bundled_font() {
        super::register();
        for family in super::FAMILIES {
            let font: FontDesc = (family, 20.0).into_font();
            let (w, h) = font.box_size("grasp quality").unwrap();
            assert!(w > 100 && h > 10, "{family}: {w}×{h}");
            let (narrow, _) = font.box_size("ii").unwrap();
            let (wide, _) = font.box_size("WW").unwrap();
            assert!(wide > narrow, "proportional glyph widths");
        }
    }
}
