//! Tests of the `histogram` kind: the bins against hand-computed values and numpy, the figure
//! as a decodable, deterministic PNG and SVG, and parameter validation.

use super::*;
use crate::series::tests::scores;
use arrow::array::Array;
use engine::{Registry, Stage};

fn ctx(series: &[(&str, &[f64])]) -> Context {
    Context::for_test(series.iter().map(|(n, v)| (n.to_string(), scores(v))), 0)
}

fn run(params: &HistogramParams, series: &[(&str, &[f64])]) -> Outputs {
    Histogram::run(params, &ctx(series)).unwrap()
}

fn table(outputs: &Outputs) -> &RecordBatch {
    match &outputs["bins"] {
        Artifact::Table(t) => t,
        other => panic!("expected a table, got {other:?}"),
    }
}

fn file<'a>(outputs: &'a Outputs, port: &str) -> &'a [u8] {
    match &outputs[port] {
        Artifact::File(bytes) => bytes,
        other => panic!("expected a file, got {other:?}"),
    }
}

fn f64s(t: &RecordBatch, name: &str) -> Vec<f64> {
    let c = t.column_by_name(name).unwrap().as_any().downcast_ref::<Float64Array>().unwrap();
    c.values().to_vec()
}

fn i64s(t: &RecordBatch, name: &str) -> Vec<i64> {
    let c = t.column_by_name(name).unwrap().as_any().downcast_ref::<Int64Array>().unwrap();
    c.values().to_vec()
}

fn strings(t: &RecordBatch, name: &str) -> Vec<String> {
    let c = t.column_by_name(name).unwrap().as_any().downcast_ref::<StringArray>().unwrap();
    c.iter().map(|s| s.unwrap().to_string()).collect()
}

/// Decoded PNG: (width, height, RGB bytes).
fn decode(png_bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let mut reader = png::Decoder::new(png_bytes).read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn has_color(rgb: &[u8], color: RGBColor) -> bool {
    rgb.chunks_exact(3).any(|p| p == [color.0, color.1, color.2])
}

use plotters::style::RGBColor;

#[test]
fn bins_match_hand_computed_counts_and_densities() {
    let params = HistogramParams { bins: 3, ..Default::default() };
    let out = run(&params, &[("b", &[2.0, 3.0]), ("a", &[0.0, 1.0, 1.0, 2.0, f64::NAN])]);
    let t = table(&out);
    let names: Vec<_> = t.schema().fields().iter().map(|f| f.name().clone()).collect();
    assert_eq!(names, ["series", "bin_lo", "bin_hi", "count", "density"]);
    assert_eq!(strings(t, "series"), ["a", "a", "a", "b", "b", "b"]);
    // Shared edges 0, 1, 2, 3 over both series; the last bin holds 3.0.
    assert_eq!(f64s(t, "bin_lo"), [0.0, 1.0, 2.0, 0.0, 1.0, 2.0]);
    assert_eq!(f64s(t, "bin_hi"), [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]);
    assert_eq!(i64s(t, "count"), [1, 2, 1, 0, 0, 2]);
    assert_eq!(f64s(t, "density"), [0.25, 0.5, 0.25, 0.0, 0.0, 1.0]);
}

#[test]
fn an_explicit_range_leaves_values_out_and_order_sets_the_series() {
    let params = HistogramParams {
        bins: 2,
        range: Some([0.0, 1.0]),
        order: vec!["b".into()],
        ..Default::default()
    };
    let out = run(&params, &[("a", &[-1.0, 0.25, 0.75, 0.8, 5.0]), ("b", &[9.0])]);
    let t = table(&out);
    assert_eq!(strings(t, "series"), ["b", "b", "a", "a"]);
    assert_eq!(i64s(t, "count"), [0, 0, 1, 2]);
    // a: 3 values in range, bins of width 0.5; b: none in range, density 0.
    assert_eq!(f64s(t, "density"), [0.0, 0.0, 1.0 / 1.5, 2.0 / 1.5]);
}

/// The numpy fixture (`tools/gen_series_fixture.py`): `np.histogram` on a shared range.
#[test]
fn bins_match_numpy() {
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("../../fixtures/series_numpy.json")).unwrap();
    let values = |name: &str| -> Vec<f64> {
        let bits = fixture["series"][name]["bits"].as_array().unwrap();
        bits.iter().map(|b| f64::from_bits(b.as_u64().unwrap())).collect()
    };
    let floats = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect()
    };
    let cases = fixture["histograms"].as_array().unwrap();
    assert_eq!(cases.len(), 3);
    for case in cases {
        let names: Vec<String> =
            case["series"].as_array().unwrap().iter().map(|s| s.as_str().unwrap().into()).collect();
        let range =
            case["range"].as_array().map(|r| [r[0].as_f64().unwrap(), r[1].as_f64().unwrap()]);
        let params = HistogramParams {
            bins: fixture["bins"].as_u64().unwrap() as u32,
            range,
            ..Default::default()
        };
        let data: Vec<(String, Vec<f64>)> = names.iter().map(|n| (n.clone(), values(n))).collect();
        let ctx = Context::for_test(data.iter().map(|(n, v)| (n.clone(), scores(v))), 0);
        let out = Histogram::run(&params, &ctx).unwrap();
        let t = table(&out);
        let edges = floats(&case["edges"]);
        let rows_per_series = edges.len() - 1;
        for (k, name) in names.iter().enumerate() {
            let rows = k * rows_per_series..(k + 1) * rows_per_series;
            assert!(strings(t, "series")[rows.clone()].iter().all(|s| s == name));
            let counts: Vec<i64> = case["counts"][name]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_i64().unwrap())
                .collect();
            assert_eq!(i64s(t, "count")[rows.clone()], counts[..], "{name} {range:?}");
            let density = floats(&case["density"][name]);
            for (got, want) in f64s(t, "density")[rows.clone()].iter().zip(&density) {
                assert!((got - want).abs() <= 1e-9 * want.abs(), "{name}: {got} vs {want}");
            }
            for (got, want) in f64s(t, "bin_lo")[rows].iter().zip(&edges) {
                assert!((got - want).abs() <= 1e-12 * want.abs().max(1e-300), "{got} vs {want}");
            }
        }
    }
}

#[test]
fn the_figure_is_a_png_of_the_requested_size_showing_every_series() {
    let params = HistogramParams {
        width: 640,
        height: 400,
        title: "Grasp quality".into(),
        ..Default::default()
    };
    let out = run(&params, &[("pg", &[0.1, 0.2, 0.2, 0.3]), ("plain", &[0.25, 0.4, 0.5])]);
    let (w, h, rgb) = decode(file(&out, "figure"));
    assert_eq!((w, h), (640, 400));
    // The step outlines are drawn in the series' solid colors.
    assert!(has_color(&rgb, draw_palette(0)), "first series color");
    assert!(has_color(&rgb, draw_palette(1)), "second series color");
    assert!(!has_color(&rgb, draw_palette(2)), "only two series");
    // Text is drawn: the title band above the plot is not blank.
    let dark_in_title =
        (0..40 * w as usize).filter(|i| rgb[3 * i..3 * i + 3].iter().all(|&c| c < 100)).count();
    assert!(dark_in_title > 50, "title pixels: {dark_in_title}");
}

fn draw_palette(i: usize) -> RGBColor {
    [RGBColor(31, 119, 180), RGBColor(255, 127, 14), RGBColor(44, 160, 44)][i]
}

#[test]
fn the_svg_names_the_series_means_and_axes() {
    let mut labels = BTreeMap::new();
    labels.insert("pg".to_string(), "policy gradient".to_string());
    let params = HistogramParams {
        title: "Grasp quality".into(),
        xlabel: "mean robust quality".into(),
        density: true,
        labels,
        ..Default::default()
    };
    let out = run(&params, &[("pg", &[1.0, 2.0, f64::NAN]), ("plain", &[2.0, 4.0])]);
    let svg = std::str::from_utf8(file(&out, "svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..40]);
    for text in [
        "Grasp quality",
        "mean robust quality",
        "density",
        "policy gradient (n = 2, 1 NaN dropped)",
        "policy gradient mean = 1.5",
        "plain (n = 2)",
        "plain mean = 3",
    ] {
        assert!(svg.contains(text), "missing `{text}`");
    }
}

#[test]
fn the_same_input_gives_the_same_bytes() {
    let params = HistogramParams { title: "t".into(), ..Default::default() };
    let series: &[(&str, &[f64])] = &[("a", &[0.5, 0.7, 0.9, 0.7]), ("b", &[0.1, 0.7])];
    let first = run(&params, series);
    let second = run(&params, series);
    assert_eq!(first, second);
    // A different title changes the picture.
    let other = run(&HistogramParams { title: "u".into(), ..Default::default() }, series);
    assert_ne!(file(&first, "figure"), file(&other, "figure"));
    assert_eq!(table(&first), table(&other));
}

#[test]
fn one_value_and_one_bin_still_draw() {
    let params = HistogramParams { bins: 1, ..Default::default() };
    let out = run(&params, &[("only", &[7.0])]);
    assert_eq!(f64s(table(&out), "bin_lo"), [6.5]);
    assert_eq!(i64s(table(&out), "count"), [1]);
    let (w, h, _) = decode(file(&out, "figure"));
    assert_eq!((w, h), (960, 600));
}

#[test]
fn labels_for_series_that_are_not_connected_are_errors() {
    let mut labels = BTreeMap::new();
    labels.insert("pgg".to_string(), "x".to_string());
    let params = HistogramParams { labels, ..Default::default() };
    let e = Histogram::run(&params, &ctx(&[("pg", &[1.0])])).unwrap_err();
    assert_eq!(
        e.to_string(),
        "`labels` names series `pgg`, which is not connected (connected: pg)"
    );
    let e = Histogram::run(&HistogramParams::default(), &ctx(&[("pg", &[]), ("plain", &[1.0])]));
    assert!(e.unwrap_err().to_string().contains("series `pg` is empty"));
}

#[test]
fn parameters_have_defaults_and_are_validated() {
    let mut registry = Registry::default();
    registry.register::<Histogram>();
    let stage: &dyn Stage = registry.get("histogram").unwrap();
    let resolved = stage.resolve(&serde_json::json!({"bins": 20})).unwrap();
    assert_eq!(resolved["bins"], 20);
    assert_eq!(resolved["density"], false);
    assert_eq!(resolved["xlabel"], "score");
    assert_eq!(resolved["range"], serde_json::Value::Null);
    let path = |raw: serde_json::Value| stage.resolve(&raw).unwrap_err().path;
    assert_eq!(path(serde_json::json!({"bins": 0})), "bins");
    assert_eq!(path(serde_json::json!({"range": [1.0, 1.0]})), "range");
    assert_eq!(path(serde_json::json!({"range": [2.0, 1.0]})), "range");
    assert_eq!(path(serde_json::json!({"width": 10})), "width");
    assert_eq!(path(serde_json::json!({"height": 100000})), "height");
    assert_eq!(path(serde_json::json!({"bin": 3})), "bin");
    assert!(stage.resolve(&serde_json::json!({"range": [0.0]})).is_err());
}

#[test]
fn numbers_are_formatted_for_people() {
    use crate::figure::{format_tick, format_value};
    assert_eq!(format_value(0.000886), "0.000886");
    assert_eq!(format_value(0.0000886), "8.86e-5");
    assert_eq!(format_value(5.13), "5.13");
    assert_eq!(format_value(14.86), "14.86");
    assert_eq!(format_value(3.0), "3");
    assert_eq!(format_value(123456.0), "1.235e5");
    assert_eq!(format_tick(0.0004, 0.0018), "0.0004");
    assert_eq!(format_tick(20.0, 140.0), "20");
    assert_eq!(format_tick(0.5, 3.0), "0.5");
    assert_eq!(format_tick(2e-7, 1e-6), "2e-7");
    // A zero tick that the axis arithmetic left at ±1e-20.
    assert_eq!(format_tick(-1.3e-20, 0.0003), "0");
}
