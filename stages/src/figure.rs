//! What every figure shares: a [`Drawing`] is drawn once for PNG (plotters' bitmap backend,
//! encoded with fixed settings, so the same pixels always give the same bytes) and once for SVG
//! from the same code; the series palette; the order of named inputs ([`named_order`]); and
//! number formatting for legends and ticks.

use std::collections::BTreeMap;

use engine::StageError;
use plotters::coord::Shift;
use plotters::prelude::*;

/// A figure that draws itself on any plotters backend.
pub trait Drawing {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);

    /// Paint the figure onto `root` (of [`Drawing::size`], already white, the fonts registered).
    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>>;

    /// Draw onto `root` (already of [`Drawing::size`]): the fonts registered, a white
    /// background, then [`Drawing::paint`].
    fn draw<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        crate::fonts::register();
        root.fill(&WHITE)?;
        self.paint(root)
    }

    /// The figure's 8-bit RGB pixels with its width and height; `format` names the file format
    /// they are for in an error.
    fn rgb(&self, format: &str) -> Result<(Vec<u8>, u32, u32), StageError> {
        let (w, h) = self.size();
        let mut rgb = vec![0u8; w as usize * h as usize * 3];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            self.draw(&root).map_err(|e| drawing_failed(format, e))?;
            root.present().map_err(|e| drawing_failed(format, e))?;
        }
        Ok((rgb, w, h))
    }

    /// The figure as PNG bytes (8-bit RGB).
    fn png(&self) -> Result<Vec<u8>, StageError> {
        let (rgb, w, h) = self.rgb("PNG")?;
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

/// The font size for `text` as a caption `width` pixels wide on `root`: `size`, or the largest
/// whole size down to `min` at which the text fits, so that a long title shrinks instead of
/// running off both edges of the figure (at `min` it is clipped). The fonts measure the same on
/// every backend, so PNG and SVG agree.
pub fn fitted_size<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: &str,
    size: f64,
    min: f64,
    width: f64,
) -> f64 {
    let mut s = size;
    while s > min {
        let style = TextStyle::from(("sans-serif", s).into_font());
        match root.estimate_text_size(text, &style) {
            Ok((w, _)) if w as f64 > width => s -= 1.0,
            _ => break,
        }
    }
    s.max(min)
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

/// The order in which a figure draws the inputs connected under `connected` (the names of a
/// variadic port, `what` saying what they are: "checkpoint", "table"): the names in `order`
/// first, in that order, then the others in the order given. An error when `order` or the keys
/// of `labels` name an input that is not connected, or when nothing is connected.
pub fn named_order<'a>(
    connected: &[&'a str],
    order: &[String],
    labels: &BTreeMap<String, String>,
    what: &str,
) -> Result<Vec<&'a str>, StageError> {
    if connected.is_empty() {
        return Err(StageError::failed(format!("no {what} connected: connect at least one")));
    }
    let unknown = |param: &str, name: &str| {
        StageError::failed(format!(
            "`{param}` names {what} `{name}`, which is not connected (connected: {})",
            connected.join(", ")
        ))
    };
    let mut out: Vec<&str> = Vec::with_capacity(connected.len());
    for wanted in order {
        let Some(&name) = connected.iter().find(|n| **n == wanted.as_str()) else {
            return Err(unknown("order", wanted));
        };
        if !out.contains(&name) {
            out.push(name);
        }
    }
    if let Some(name) = labels.keys().find(|k| !connected.contains(&k.as_str())) {
        return Err(unknown("labels", name));
    }
    out.extend(connected.iter().filter(|n| !order.iter().any(|o| o.as_str() == **n)));
    Ok(out)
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

/// What figure tests share: reading a PNG back.
#[cfg(test)]
pub(crate) mod testing {
    /// A PNG's width, height and 8-bit RGB pixels (rows top to bottom).
    pub fn decode_png(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
        let mut reader = png::Decoder::new(bytes).read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        buf.truncate(info.buffer_size());
        (info.width, info.height, buf)
    }

    /// The bytes of the file output `port`.
    pub fn file<'a>(outputs: &'a engine::Outputs, port: &str) -> &'a [u8] {
        match &outputs[port] {
            engine::Artifact::File(bytes) => bytes,
            other => panic!("expected a file at `{port}`, got {other:?}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_inputs_are_ordered_and_unknown_names_refused() {
        let connected = ["acgan", "none", "sagan"];
        let labels = BTreeMap::from([("none".to_string(), "no attention".to_string())]);
        let order = |o: &[&str]| {
            let o: Vec<String> = o.iter().map(|s| s.to_string()).collect();
            named_order(&connected, &o, &labels, "checkpoint").map_err(|e| e.to_string())
        };
        assert_eq!(order(&[]).unwrap(), ["acgan", "none", "sagan"]);
        assert_eq!(order(&["sagan", "none", "sagan"]).unwrap(), ["sagan", "none", "acgan"]);
        let e = order(&["biggan"]).unwrap_err();
        assert!(
            e.contains("`order` names checkpoint `biggan`") && e.contains("acgan, none"),
            "{e}"
        );
        let bad = BTreeMap::from([("nil".to_string(), String::new())]);
        let e = named_order(&connected, &[], &bad, "table").unwrap_err().to_string();
        assert!(e.contains("`labels` names table `nil`"), "{e}");
        assert!(named_order(&[], &[], &BTreeMap::new(), "table").is_err());
    }

    #[test]
    fn a_long_caption_shrinks_to_fit_and_a_short_one_keeps_its_size() {
        crate::fonts::register();
        let mut rgb = vec![0u8; 400 * 100 * 3];
        let root = BitMapBackend::with_buffer(&mut rgb, (400, 100)).into_drawing_area();
        let width = |text: &str, size: f64| {
            let style = TextStyle::from(("sans-serif", size).into_font());
            root.estimate_text_size(text, &style).unwrap().0 as f64
        };
        assert_eq!(fitted_size(&root, "short", 22.0, 12.0, 372.0), 22.0);
        let long = "a title far longer than four hundred pixels can hold at this size";
        assert!(width(long, 22.0) > 372.0, "the test title must not fit at 22");
        let s = fitted_size(&root, long, 22.0, 8.0, 372.0);
        assert!((8.0..22.0).contains(&s), "{s}");
        assert!(width(long, s) <= 372.0 && width(long, s + 1.0) > 372.0, "{s}");
        assert_eq!(fitted_size(&root, &long.repeat(5), 22.0, 8.0, 372.0), 8.0);
    }
}
