//! Tests of `success_figure`: counts summed over colours, panels and groups in the spec's
//! order, bar heights in pixels proportional to the rates, determinism, and the errors for
//! tables of another schema.

use std::sync::Arc;

use arrow::array::{ArrayRef, Float64Array, StringArray, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use plotters::style::RGBColor;

use super::*;
use crate::figure::series_color;
use crate::figure::testing::{decode_png, file};

/// A row of a success table: object, colour, task, condition, episodes, successes.
type Row = (&'static str, &'static str, &'static str, &'static str, u32, u32);

/// A success table of `rows`.
fn success(rows: &[Row]) -> RecordBatch {
    let text = |f: fn(&Row) -> &'static str| -> ArrayRef {
        Arc::new(StringArray::from_iter_values(rows.iter().map(f)))
    };
    let columns: Vec<ArrayRef> = vec![
        text(|_| "learned"),
        text(|r| r.0),
        text(|r| r.1),
        text(|r| r.2),
        text(|r| r.3),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.4))),
        Arc::new(UInt32Array::from_iter_values(rows.iter().map(|r| r.5))),
        Arc::new(Float64Array::from_iter_values(rows.iter().map(|r| r.5 as f64 / r.4 as f64))),
    ];
    RecordBatch::try_new(Arc::new(success_schema()), columns).unwrap()
}

fn run(params: &SuccessFigureParams, tables: &[(&str, RecordBatch)]) -> Result<Outputs, String> {
    let inputs = tables.iter().map(|(n, t)| (n.to_string(), Artifact::Table(t.clone())));
    SuccessFigure::run(params, &Context::for_test(inputs, 0)).map_err(|e| e.to_string())
}

/// The vertical runs of `color`'s pixels below the header, left to right: per bar (a run of
/// adjacent columns holding the color) the number of colored pixels in its middle column.
fn bar_heights(rgb: &[u8], width: u32, top: u32, color: RGBColor) -> Vec<u32> {
    let height = rgb.len() as u32 / 3 / width;
    let count = |x: u32| {
        (top..height)
            .filter(|&y| {
                let at = ((y * width + x) * 3) as usize;
                rgb[at..at + 3] == [color.0, color.1, color.2]
            })
            .count() as u32
    };
    let columns: Vec<u32> = (0..width).map(count).collect();
    let mut bars = Vec::new();
    let mut x = 0;
    while x < width as usize {
        if columns[x] == 0 {
            x += 1;
            continue;
        }
        let start = x;
        while x < width as usize && columns[x] > 0 {
            x += 1;
        }
        bars.push(columns[(start + x) / 2]);
    }
    bars
}

#[test]
fn counts_are_summed_over_colours_and_keyed_in_the_specs_order() {
    let t = success(&[
        ("box", "red", "pick", "benign", 2, 1),
        ("box", "blue", "pick", "benign", 3, 3),
        ("bowl", "red", "push", "visual", 1, 0),
        ("mug", "red", "pick", "benign", 1, 1),
    ]);
    let counts = read_counts("teacher", &t).unwrap();
    assert_eq!(counts[&key("pick", "benign", "box")], (4, 5));
    let order: Vec<(&str, &str, &str)> =
        counts.keys().map(|k| (k.0 .1.as_str(), k.1 .1.as_str(), k.2 .1.as_str())).collect();
    // Objects in the seed's order (bowl … box), an unknown one after them.
    assert_eq!(
        order,
        [("pick", "benign", "box"), ("pick", "benign", "mug"), ("push", "visual", "bowl")]
    );
    assert!(key("pick", "benign", "bowl") < key("pick", "benign", "box"));
    assert!(key("pick", "visual", "bowl") > key("pick", "physical", "box"));
}

#[test]
fn bar_heights_follow_the_rates_and_the_mean_pools_the_objects() {
    // One task and condition, three objects; `a` over two colours.
    let a = success(&[
        ("bowl", "red", "pick", "benign", 2, 2),
        ("bowl", "blue", "pick", "benign", 2, 2),
        ("ball", "red", "pick", "benign", 4, 2),
        ("box", "red", "pick", "benign", 4, 1),
    ]);
    let b = success(&[
        ("bowl", "red", "pick", "benign", 5, 1),
        ("ball", "red", "pick", "benign", 5, 5),
        ("box", "red", "pick", "benign", 5, 3),
    ]);
    let params = SuccessFigureParams { order: vec!["b".into()], ..Default::default() };
    let out = run(&params, &[("a", a.clone()), ("b", b.clone())]).unwrap();
    let png = file(&out, "figure");
    assert_eq!(png, file(&run(&params, &[("a", a), ("b", b)]).unwrap(), "figure"));
    let (w, h, rgb) = decode_png(png);
    let tables = [("b".to_string(), Counts::new())];
    let top = Figure::new(&tables, &params).header_height();
    assert_eq!((w, h), (960, top + 260));
    // `b` is first (series color 0), `a` second; groups bowl, ball, box, mean.
    let b_rates = [0.2, 1.0, 0.6, 9.0 / 15.0];
    let a_rates = [1.0, 0.5, 0.25, 7.0 / 12.0];
    let b_bars = bar_heights(&rgb, w, top, series_color(0));
    let a_bars = bar_heights(&rgb, w, top, series_color(1));
    assert_eq!((b_bars.len(), a_bars.len()), (4, 4), "{b_bars:?} {a_bars:?}");
    let full = f64::from(b_bars[1]);
    assert_eq!(f64::from(a_bars[0]), full, "both 100% bars are as tall");
    assert!(full > 100.0, "{full}");
    for (bars, rates) in [(&b_bars, &b_rates), (&a_bars, &a_rates)] {
        for (&px, &rate) in bars.iter().zip(rates.iter()) {
            assert!((f64::from(px) - rate * full).abs() <= 2.0, "{px} px for {rate} of {full}");
        }
    }
}

#[test]
fn panels_per_task_and_condition_and_missing_cells_draw_no_bar() {
    let a = success(&[
        ("box", "red", "pick", "benign", 2, 2),
        ("box", "red", "pick", "physical", 2, 1),
        ("box", "red", "push", "benign", 2, 0),
    ]);
    // `b` was only evaluated benign on pick.
    let b = success(&[("box", "red", "pick", "benign", 2, 1)]);
    let tables = [
        ("a".to_string(), read_counts("a", &a).unwrap()),
        ("b".to_string(), read_counts("b", &b).unwrap()),
    ];
    let params = SuccessFigureParams::default();
    let figure = Figure::new(&tables, &params);
    assert_eq!(figure.panels(), 3);
    let (w, h, rgb) = decode_png(&figure.png().unwrap());
    assert_eq!(h, figure.header_height() + 3 * 260);
    // `b`: box and mean in the first panel only; `a`: two in each of the first two, none where
    // it never succeeded.
    let panel = |k: u32| {
        let y0 = figure.header_height() + k * 260;
        rgb[(y0 * w * 3) as usize..((y0 + 260) * w * 3) as usize].to_vec()
    };
    let bars = |k: u32, i: usize| bar_heights(&panel(k), w, 0, series_color(i)).len();
    assert_eq!([bars(0, 0), bars(1, 0), bars(2, 0)], [2, 2, 0]);
    assert_eq!([bars(0, 1), bars(1, 1), bars(2, 1)], [2, 0, 0]);
    let svg = figure.svg().unwrap();
    for text in ["pick, benign", "pick, physical", "push, benign", "mean", "2/2", "1/2", "0/2", "–"]
    {
        assert!(svg.contains(text), "{text}");
    }
}

#[test]
fn tables_of_another_schema_are_refused_naming_the_input() {
    let good = success(&[("box", "red", "pick", "benign", 2, 1)]);
    let params = SuccessFigureParams::default();
    // Episodes as float64.
    let mut columns = good.columns().to_vec();
    columns[5] = Arc::new(Float64Array::from(vec![2.0]));
    let mut fields: Vec<Field> = good.schema().fields().iter().map(|f| (**f).clone()).collect();
    fields[5] = Field::new("episodes", DataType::Float64, false);
    let float = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
    let e = run(&params, &[("teacher", good.clone()), ("bilstm", float)]).unwrap_err();
    assert!(e.contains("bilstm") && e.contains("`episodes` is Float64, expected UInt32"), "{e}");
    // A table without `successes`.
    let short = good.project(&[0, 1, 2, 3, 4, 5, 7]).unwrap();
    let e = run(&params, &[("none", short)]).unwrap_err();
    assert!(e.contains("none") && e.contains("missing column `successes`"), "{e}");
    let bad = success(&[("box", "red", "pick", "benign", 2, 3)]);
    let e = run(&params, &[("expert", bad)]).unwrap_err();
    assert!(e.contains("expert") && e.contains("3 successes in 2 episodes"), "{e}");
    let e = SuccessFigure::run(
        &params,
        &Context::for_test([("x".to_string(), Artifact::File(vec![1]))], 0),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("x") && e.contains("got a file"), "{e}");
    let labels = SuccessFigureParams {
        labels: BTreeMap::from([("nope".into(), "?".into())]),
        ..Default::default()
    };
    assert!(run(&labels, &[("a", good)]).unwrap_err().contains("`labels` names success table"));
    for (p, path) in [
        (SuccessFigureParams { width: 100, ..Default::default() }, "width"),
        (SuccessFigureParams { panel_height: 10, ..Default::default() }, "panel_height"),
    ] {
        assert_eq!(SuccessFigure::validate(&p).unwrap_err().path, path);
    }
}
