//! What every figure shares: a [`Drawing`] is drawn once for PNG (plotters' bitmap backend,
//! encoded with fixed settings, so the same pixels always give the same bytes) and once for SVG
//! from the same code; the series palette; and number formatting for legends and ticks.

use engine::StageError;
use plotters::coord::Shift;
use plotters::prelude::*;

/// A figure that draws itself on any plotters backend.
pub trait Drawing {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);

    /// Draw onto `root` (already of [`Drawing::size`]).
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>;

    /// The figure as PNG bytes (8-bit RGB).
    fn png(&self) -> Result<Vec<u8>, StageError> {
        let (w, h) = self.size();
        let mut rgb = vec![0u8; w as usize * h as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            self.draw(&root).map_err(|e| drawing_failed("PNG", e))?;
            root.present().map_err(|e| drawing_failed("PNG", e))?;
        }
        encode_png(&rgb, w, h)
    }

    /// The figure as an SVG document.
    fn svg(&self) -> Result<String, StageError> {
        let mut out = String::new();
        {
            let root = SVGBackend::with_string(&mut out, self.size()).into_drawing_area();
            self.draw(&root).map_err(|e| drawing_failed("SVG", e))?;
            root.present().map_err(|e| drawing_failed("SVG", e))?;
        }
        Ok(out)
    }
}

/// Series colors, in order (matplotlib's "tab10"); they repeat after ten series.
pub const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// The color of the `i`-th series.
pub fn series_color(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

/// The stage error for a failed drawing on the `what` ("PNG", "SVG") backend.
pub fn drawing_failed<E: std::error::Error + Send + Sync>(
    what: &str,
    error: DrawingAreaErrorKind<E>,
) -> StageError {
    StageError::failed(format!("drawing the {what} figure: {error}"))
}

/// 8-bit RGB pixels (`w`·`h`·3 bytes, rows top to bottom) as PNG, with no timestamps or other
/// varying chunks.
pub fn encode_png(rgb: &[u8], w: u32, h: u32) -> Result<Vec<u8>, StageError> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, w, h);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Default);
    encoder.set_filter(png::FilterType::Paeth);
    let encoded = encoder.write_header().and_then(|mut writer| {
        writer.write_image_data(rgb)?;
        writer.finish()
    });
    encoded.map_err(|e| StageError::failed(format!("encoding the PNG: {e}")))?;
    Ok(out)
}

/// A value for a legend: four significant digits, scientific notation when very small or large.
pub fn format_value(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let magnitude = v.abs().log10().floor();
    if !(-4.0..5.0).contains(&magnitude) {
        let s = format!("{v:.3e}");
        let (mantissa, exponent) = s.split_once('e').unwrap_or((&s, "0"));
        return format!("{}e{exponent}", trim_zeros(mantissa));
    }
    let decimals = (3.0 - magnitude).max(0.0) as usize;
    trim_zeros(&format!("{v:.decimals$}")).to_string()
}

/// A tick label on an axis spanning `span`: as many decimals as the tick spacing needs,
/// scientific notation for very fine ticks.
pub fn format_tick(v: f64, span: f64) -> String {
    let step = span / 10.0;
    let decimals = (-step.log10().floor()).max(0.0) as usize;
    // A tick at zero computed as lo + k·step may come out as ±1e-20: still zero.
    if v == 0.0 || v.abs() < step.abs() * 1e-9 {
        return "0".to_string();
    }
    if decimals > 5 {
        let s = format!("{v:.2e}");
        let (mantissa, exponent) = s.split_once('e').unwrap_or((&s, "0"));
        return format!("{}e{exponent}", trim_zeros(mantissa));
    }
    format!("{v:.decimals$}")
}

fn trim_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}
