//! Tests of the `training_curves` kind: the moving average against a naive reference, reading
//! logs of every shape (plain, finetune, with diagnostic columns added, with columns missing),
//! the panels they give, and the figure as a decodable, deterministic PNG and SVG.

use std::sync::Arc;

use arrow::array::{Float64Array, Int64Array, StringArray, UInt64Array};
use arrow::datatypes::{Field, Schema};
use engine::Registry;
use gan::LogRow;
use plotters::style::RGBColor;

use super::*;
use crate::artifacts::log::log_table;
use crate::figure::{series_color, Drawing};

fn rows(n: u64, start: u64, quality: bool) -> Vec<LogRow> {
    (0..n)
        .map(|i| {
            let t = i as f64;
            LogRow {
                iteration: start + i + 1,
                loss_d: 1.4 - 0.002 * t + 0.05 * (t * 0.7).sin(),
                loss_g: 0.7 + 0.003 * t + 0.04 * (t * 1.3).cos(),
                d_real: 0.6 + 0.1 * (t * 0.2).sin(),
                d_fake: 0.3 + 0.1 * (t * 0.3).cos(),
                d_updated: i % 3 != 0,
                quality_mean: quality.then(|| 0.0003 + 0.00001 * (t * 0.5).sin()),
                quality_std: quality.then_some(0.00015),
                quality_d_corr: quality.then(|| 0.1 * (t * 0.1).sin()),
                effective_batch: quality.then_some(14.5),
                weight_mean: quality.then_some(1.0),
                surrogate_corr: None,
                seconds: 0.0,
            }
        })
        .collect()
}

fn plain_log(n: u64) -> RecordBatch {
    log_table(&rows(n, 600, false), false).unwrap()
}

fn pg_log(n: u64) -> RecordBatch {
    log_table(&rows(n, 600, true), true).unwrap()
}

fn run(params: &TrainingCurvesParams, logs: &[(&str, RecordBatch)]) -> Outputs {
    let ctx =
        Context::for_test(logs.iter().map(|(n, t)| (n.to_string(), Artifact::Table(t.clone()))), 0);
    TrainingCurves::run(params, &ctx).unwrap()
}

fn file<'a>(outputs: &'a Outputs, port: &str) -> &'a [u8] {
    match &outputs[port] {
        Artifact::File(bytes) => bytes,
        other => panic!("expected a file, got {other:?}"),
    }
}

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

fn figure(logs: &[(&str, RecordBatch)], params: &TrainingCurvesParams) -> Figure {
    let logs = logs.iter().map(|(n, t)| Log::from_table(n, t).unwrap()).collect();
    Figure::new(logs, params).unwrap()
}

/// The naive definition: the mean of the values present in the window ending at each row.
fn reference(values: &[Option<f64>], window: usize) -> Vec<Option<f64>> {
    let mut out = Vec::new();
    for i in 0..values.len() {
        if values[i].is_none() {
            out.push(None);
            continue;
        }
        let (mut sum, mut n) = (0.0, 0);
        for v in values.iter().take(i + 1).skip((i + 1).saturating_sub(window)).flatten() {
            sum += v;
            n += 1;
        }
        out.push(Some(sum / n as f64));
    }
    out
}

#[test]
fn the_moving_average_is_the_trailing_mean_of_the_values_present() {
    let v = [Some(1.0), Some(3.0), Some(5.0), None, Some(7.0), Some(9.0)];
    assert_eq!(moving_average(&v, 0), v);
    assert_eq!(moving_average(&v, 1), v);
    // Window 2: (1), (1+3)/2, (3+5)/2, gap, (7) (the row before is missing), (7+9)/2.
    assert_eq!(
        moving_average(&v, 2),
        [Some(1.0), Some(2.0), Some(4.0), None, Some(7.0), Some(8.0)]
    );
    // Window 3 at row 4 sees rows 2..=4: 5 and 7.
    assert_eq!(moving_average(&v, 3)[4], Some(6.0));
    // A window longer than the log is the running mean.
    assert_eq!(moving_average(&v, 100)[5], Some(5.0));
    let long: Vec<Option<f64>> =
        (0..300).map(|i| (i % 17 != 5).then(|| (i as f64 * 0.37).sin())).collect();
    for window in [2, 5, 20, 299, 400] {
        assert_eq!(moving_average(&long, window), reference(&long, window), "window {window}");
    }
}

#[test]
fn logs_are_read_with_or_without_their_optional_columns() {
    let log = Log::from_table("pg", &pg_log(5)).unwrap();
    assert_eq!(log.iterations, [601.0, 602.0, 603.0, 604.0, 605.0]);
    let names: Vec<&str> = log.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "loss_d",
            "loss_g",
            "d_real",
            "d_fake",
            "d_updated",
            "quality_mean",
            "quality_std",
            "quality_d_corr",
            "effective_batch",
            "weight_mean",
            "surrogate_corr"
        ]
    );
    let updated = log.column("d_updated").unwrap();
    assert!(updated.boolean);
    assert_eq!(updated.values[..3], [Some(0.0), Some(1.0), Some(1.0)]);
    // A plain log's quality column is all null: there is no quality to draw.
    let plain = Log::from_table("plain", &plain_log(5)).unwrap();
    assert!(plain.column("quality_mean").is_none());
    assert!(plain.column("loss_d").is_some());
    // A log of only some of the columns, an integer iteration of another width, text and
    // non-finite values.
    let schema = Schema::new(vec![
        Field::new("iteration", DataType::Int64, false),
        Field::new("loss_g", DataType::Float64, true),
        Field::new("note", DataType::Utf8, false),
        Field::new("batch", DataType::Int64, false),
    ]);
    let t = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from(vec![1, 2, 3])),
            Arc::new(Float64Array::from(vec![Some(0.5), Some(f64::NAN), None])),
            Arc::new(StringArray::from(vec!["a", "b", "c"])),
            Arc::new(Int64Array::from(vec![16, 12, 16])),
        ],
    )
    .unwrap();
    let log = Log::from_table("x", &t).unwrap();
    let names: Vec<&str> = log.columns.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(names, ["loss_g", "batch"]);
    assert_eq!(log.columns[0].values, [Some(0.5), None, None]);
    assert_eq!(log.columns[1].values, [Some(16.0), Some(12.0), Some(16.0)]);
}

#[test]
fn bad_logs_are_errors_that_name_the_log() {
    let no_iteration = RecordBatch::try_new(
        Arc::new(Schema::new(vec![Field::new("loss_d", DataType::Float64, false)])),
        vec![Arc::new(Float64Array::from(vec![1.0]))],
    )
    .unwrap();
    let e = Log::from_table("pg", &no_iteration).unwrap_err().to_string();
    assert_eq!(e, "input `pg`: no `iteration` column (columns: loss_d)");
    let float_iteration = RecordBatch::try_new(
        Arc::new(Schema::new(vec![Field::new("iteration", DataType::Float64, false)])),
        vec![Arc::new(Float64Array::from(vec![1.0]))],
    )
    .unwrap();
    let e = Log::from_table("pg", &float_iteration).unwrap_err().to_string();
    assert_eq!(e, "input `pg`: column `iteration` is Float64, expected an integer");
    let e = Log::from_table("pg", &plain_log(0)).unwrap_err().to_string();
    assert_eq!(e, "input `pg`: log `pg` has no rows");
    // Nothing to draw at all.
    let only_iteration = RecordBatch::try_new(
        Arc::new(Schema::new(vec![Field::new("iteration", DataType::UInt64, false)])),
        vec![Arc::new(UInt64Array::from(vec![1, 2]))],
    )
    .unwrap();
    let log = Log::from_table("empty", &only_iteration).unwrap();
    let e = Figure::new(vec![log], &TrainingCurvesParams::default()).err().unwrap().to_string();
    assert!(e.starts_with("no log has a value to draw (empty)"), "{e}");
}

#[test]
fn panels_follow_the_columns_the_logs_have() {
    let params = TrainingCurvesParams::default();
    // Plain: both losses, D outputs, D updates.
    assert_eq!(figure(&[("plain", plain_log(30))], &params).panels(), 4);
    // A finetune adds the quality panel and one per diagnostic with a value (the surrogate's
    // correlation is null throughout without a surrogate); overlaying a plain log adds nothing.
    let f = figure(&[("pg", pg_log(30)), ("plain", plain_log(30))], &params);
    assert_eq!(f.panels(), 5 + 3);
    let svg = f.svg().unwrap();
    assert!(svg.contains("effective_batch: effective batch size"), "a diagnostic's meaning");
    assert!(svg.contains("quality_d_corr: correlation of D(G(z)) with the quality"));
    assert!(!svg.contains("surrogate_corr"), "an all-null column has no panel");
    // Columns a newer log adds get panels of their own, under their names.
    let base = pg_log(30);
    let mut fields: Vec<Field> = base.schema().fields().iter().map(|f| (**f).clone()).collect();
    fields.push(Field::new("grasps_tried", DataType::UInt64, false));
    fields.push(Field::new("weights_clipped", DataType::Boolean, false));
    let mut columns = base.columns().to_vec();
    columns.push(Arc::new(UInt64Array::from((0..30).map(|i| 16 - i % 3).collect::<Vec<u64>>())));
    columns.push(Arc::new(BooleanArray::from((0..30).map(|i| i % 2 == 0).collect::<Vec<_>>())));
    let wider = RecordBatch::try_new(Arc::new(Schema::new(fields)), columns).unwrap();
    let f = figure(&[("pg", wider), ("plain", plain_log(30))], &params);
    assert_eq!(f.panels(), 5 + 3 + 2);
    let svg = f.svg().unwrap();
    assert!(svg.contains("grasps_tried"), "generic panel title");
    assert!(svg.contains("weights_clipped (share of the last 25)"));
}

#[test]
fn the_figure_is_a_png_of_the_computed_size_showing_every_log() {
    let params = TrainingCurvesParams {
        title: "Training".into(),
        width: 800,
        panel_height: 150,
        moving_average: 5,
        ..Default::default()
    };
    let out = run(&params, &[("pg", pg_log(40)), ("plain", plain_log(40))]);
    let (w, h, rgb) = decode(file(&out, "figure"));
    let f = figure(&[("pg", pg_log(40)), ("plain", plain_log(40))], &params);
    assert_eq!((w, h), f.size());
    assert_eq!(w, 800);
    assert!(h > 5 * 150, "header above five panels: {h}");
    assert!(has_color(&rgb, series_color(0)), "first log's color");
    assert!(has_color(&rgb, series_color(1)), "second log's color");
    assert!(!has_color(&rgb, series_color(2)), "only two logs");
}

#[test]
fn the_svg_names_the_panels_logs_and_smoothing() {
    let mut labels = BTreeMap::new();
    labels.insert("pg".to_string(), "PG finetune".to_string());
    let params = TrainingCurvesParams { moving_average: 10, labels, ..Default::default() };
    let out = run(&params, &[("pg", pg_log(50)), ("plain", plain_log(50))]);
    let svg = std::str::from_utf8(file(&out, "svg")).unwrap();
    assert!(svg.starts_with("<svg"), "{}", &svg[..40]);
    for text in [
        "discriminator loss",
        "generator loss",
        "mean D output (solid: real batch, dashed: generated batch)",
        "batch quality (mean ± std)",
        "share of iterations that updated D (last 10)",
        "PG finetune (50 iterations)",
        "plain (50 iterations)",
        "moving average over 10 iterations (faint: as logged)",
        "iteration",
    ] {
        assert!(svg.contains(text), "missing `{text}`");
    }
}

#[test]
fn order_puts_logs_first_and_the_same_input_gives_the_same_bytes() {
    let logs = [("a", pg_log(20)), ("b", plain_log(20))];
    let first = run(&TrainingCurvesParams::default(), &logs);
    assert_eq!(first, run(&TrainingCurvesParams::default(), &logs));
    let reordered =
        run(&TrainingCurvesParams { order: vec!["b".into()], ..Default::default() }, &logs);
    assert_ne!(file(&first, "figure"), file(&reordered, "figure"));
    let svg = String::from_utf8(file(&reordered, "svg").to_vec()).unwrap();
    assert!(svg.find("b (20 iterations)").unwrap() < svg.find("a (20 iterations)").unwrap());
}

#[test]
fn a_legend_too_wide_for_one_row_wraps() {
    let logs: Vec<(String, RecordBatch)> =
        (0..8).map(|i| (format!("a_rather_long_log_name_{i}"), plain_log(10))).collect();
    let logs: Vec<(&str, RecordBatch)> =
        logs.iter().map(|(n, t)| (n.as_str(), t.clone())).collect();
    let params = TrainingCurvesParams { moving_average: 3, ..Default::default() };
    let wide = figure(&logs, &params);
    let one = figure(&logs[..1], &params);
    // The same four panels, under a taller header.
    assert_eq!((wide.panels(), one.panels()), (4, 4));
    assert!(wide.size().1 >= one.size().1 + 2 * 24, "{:?} vs {:?}", wide.size(), one.size());
    let (w, h, _) = decode(&wide.png().unwrap());
    assert_eq!((w, h), wide.size());
}

#[test]
fn one_row_and_constant_values_still_draw() {
    let out = run(&TrainingCurvesParams::default(), &[("one", plain_log(1))]);
    let (w, _, _) = decode(file(&out, "figure"));
    assert_eq!(w, 960);
}

#[test]
fn labels_for_logs_that_are_not_connected_are_errors() {
    let mut labels = BTreeMap::new();
    labels.insert("pq".to_string(), "typo".to_string());
    let params = TrainingCurvesParams { labels, ..Default::default() };
    let ctx = Context::for_test([("pg".to_string(), Artifact::Table(pg_log(3)))], 0);
    let e = TrainingCurves::run(&params, &ctx).unwrap_err().to_string();
    assert_eq!(e, "`labels` names log `pq`, which is not connected (connected: pg)");
}

#[test]
fn an_order_naming_a_log_that_is_not_connected_is_an_error() {
    let params = TrainingCurvesParams { order: vec!["pq".to_string()], ..Default::default() };
    let ctx = Context::for_test([("pg".to_string(), Artifact::Table(pg_log(3)))], 0);
    let e = TrainingCurves::run(&params, &ctx).unwrap_err().to_string();
    assert_eq!(e, "`order` names log `pq`, which is not connected (connected: pg)");
}

#[test]
fn parameters_have_defaults_and_are_validated() {
    let mut registry = Registry::default();
    registry.register::<TrainingCurves>();
    let kind = registry.get("training_curves").unwrap();
    let defaults = kind.resolve(&serde_json::json!({})).unwrap();
    assert_eq!(defaults["moving_average"], 0);
    assert_eq!(defaults["width"], 960);
    assert_eq!(defaults["panel_height"], 220);
    for (raw, path) in [
        (serde_json::json!({ "width": 100 }), "width"),
        (serde_json::json!({ "panel_height": 50 }), "panel_height"),
        (serde_json::json!({ "moving_average": 1_000_000 }), "moving_average"),
    ] {
        assert_eq!(kind.resolve(&raw).unwrap_err().path, path, "{raw}");
    }
    assert!(kind.resolve(&serde_json::json!({ "smoothing": 3 })).is_err());
}

#[test]
fn vaegan_logs_of_the_gan_variants_overlay_with_a_panel_per_loss() {
    use crate::visuomotor::train_vaegan::{log_table, LogRow};
    use visuomotor::model::vaegan::Losses;
    // Two variants over the same iterations, as train_vaegan logs them.
    let log = |offset: f32| {
        let rows: Vec<LogRow> = (1..=20u64)
            .map(|i| {
                let t = i as f32;
                LogRow {
                    iteration: i,
                    losses: Losses {
                        d: 1.0 + offset - 0.01 * t,
                        kl: 0.1 * t,
                        reconstruction: 0.5 / t + offset,
                        cycle: 0.05,
                        adv: 0.7 + 0.02 * t.sin(),
                        feature_matching: 0.01 * t,
                    },
                }
            })
            .collect();
        log_table(&rows).unwrap()
    };
    let logs = [("sagan", log(0.0)), ("acgan", log(0.3))];
    let params = TrainingCurvesParams { order: vec!["sagan".into()], ..Default::default() };
    let f = figure(&logs, &params);
    // loss_d in the discriminator panel, then one panel per other loss.
    assert_eq!(f.panels(), 6);
    let svg = f.svg().unwrap();
    for title in ["discriminator loss", "kl", "reconstruction", "cycle", "adv", "feature_matching"]
    {
        assert!(svg.contains(title), "{title}");
    }
    assert!(svg.contains("sagan (20 iterations)") && svg.contains("acgan (20 iterations)"));
    let out = run(&params, &logs);
    let (w, h, rgb) = decode(file(&out, "figure"));
    assert_eq!((w, h), f.size());
    assert!(has_color(&rgb, series_color(0)) && has_color(&rgb, series_color(1)));
}
