//! Tests of `video_figures`: figure sizes from the layout constants, cells holding the frames'
//! exact pixels (upscaled), the GIF's frames, loop and colors, the curves' legend and lines,
//! the probes note, determinism, and the errors.

use std::collections::BTreeMap;

use super::*;
use crate::sheet::{self, BLOCK_GAP, CAPTION, GAP, HEADER, LABEL_WIDTH, MARGIN, NOTICE_SIZE};
use crate::video::frames;
use crate::video::metrics;
use crate::video::predictions::{self, Prediction};
use plotters::style::RGBColor;
use video::sim::Frame;

/// Image side of the fixtures.
const N: usize = 8;
/// Frames per fixture sequence.
const LENGTH: u16 = 6;
/// The context frame of every fixture prediction and the steps predicted (t = 1 + step).
const CONTEXT: u16 = 1;
const STEPS: u16 = 3;
/// Sixteen colors the fixture images are made of, so that GIF frames keep exact palettes.
const COLORS: [[u8; 3]; 16] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 212],
    [0, 128, 128],
    [220, 190, 255],
    [170, 110, 40],
    [128, 0, 0],
    [0, 0, 128],
    [128, 128, 0],
];

/// A fixture image: neighbouring pixels differ, and so do images of other `salt`s.
fn image(seq: u32, t: u16, salt: usize) -> Vec<u8> {
    (0..N * N)
        .flat_map(|i| {
            let (x, y) = (i % N, i / N);
            COLORS[(x + 3 * y + 5 * seq as usize + 7 * t as usize + salt) % COLORS.len()]
        })
        .collect()
}

/// The salts of the fixture models and probes (0 is the truth).
fn salt(model: &str, probe: &str) -> usize {
    match (model, probe) {
        ("multi_cdna", _) => 1,
        ("single_dna", "true") => 2,
        ("single_dna", "reversed") => 3,
        ("single_dna", "double") => 4,
        _ => 5,
    }
}

fn frames_table(sequences: u32) -> RecordBatch {
    let seqs: Vec<(u32, Vec<Frame>)> = (0..sequences)
        .map(|seq| {
            let frames = (0..LENGTH)
                .map(|t| Frame {
                    image: image(seq, t, 0),
                    state: [0.0; 5],
                    action: [0.0; 5],
                    objects: Vec::new(),
                })
                .collect();
            (seq, frames)
        })
        .collect();
    frames::to_table(N, "test_seen", &seqs, BTreeMap::new())
}

/// Predictions of `models` (model, probes) for `sequences`, steps 1..=STEPS from CONTEXT.
fn predictions_table(sequences: u32, models: &[(&str, &[&str])]) -> RecordBatch {
    let mut rows = Vec::new();
    for &(model, probes) in models {
        for &probe in probes {
            for seq in 0..sequences {
                for step in 1..=STEPS {
                    let t = CONTEXT + step;
                    rows.push(Prediction {
                        model: model.into(),
                        probe: probe.into(),
                        seq_id: seq,
                        context_t: CONTEXT,
                        t,
                        step,
                        image: image(seq, t, salt(model, probe)),
                    });
                }
            }
        }
    }
    predictions::to_table(N, &rows)
}

fn metrics_table(models: &[&str]) -> RecordBatch {
    let rows: Vec<MetricRow> = models
        .iter()
        .enumerate()
        .flat_map(|(i, &model)| {
            (1..=STEPS).map(move |step| MetricRow {
                model: model.into(),
                probe: "true".into(),
                split: "test_seen".into(),
                step,
                psnr: 30.0 - f64::from(step) - i as f64,
                ssim: 0.9 - 0.05 * f64::from(step) - 0.01 * i as f64,
                n: 4,
            })
        })
        .collect();
    metrics::to_table(&rows)
}

const ALL: &[&str] = &["true", "reversed", "double"];
const TRUE: &[&str] = &["true"];

/// The usual fixture: four sequences, `multi_cdna` (probe true) and `single_dna` (all probes).
fn inputs() -> [(String, Artifact); 3] {
    inputs_of(
        metrics_table(&["identity", "multi_cdna", "single_dna"]),
        predictions_table(4, &[("multi_cdna", TRUE), ("single_dna", ALL)]),
        frames_table(4),
    )
}

fn inputs_of(m: RecordBatch, p: RecordBatch, f: RecordBatch) -> [(String, Artifact); 3] {
    [
        ("metrics".to_string(), Artifact::Table(m)),
        ("predictions".to_string(), Artifact::Table(p)),
        ("frames".to_string(), Artifact::Table(f)),
    ]
}

fn run(params: &VideoFiguresParams, inputs: [(String, Artifact); 3]) -> Outputs {
    VideoFigures::run(params, &Context::for_test(inputs, 0)).unwrap()
}

fn run_err(params: &VideoFiguresParams, inputs: [(String, Artifact); 3]) -> String {
    match VideoFigures::run(params, &Context::for_test(inputs, 0)) {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

fn file<'a>(outputs: &'a Outputs, port: &str) -> &'a [u8] {
    match &outputs[port] {
        Artifact::File(bytes) => bytes,
        other => panic!("expected a file, got {other:?}"),
    }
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

/// The length of `count` cells of `cell` pixels with gaps.
fn span(count: u32, cell: u32) -> u32 {
    count * cell + (count - 1) * GAP
}

/// Checks that the `cell`×`cell` square at (x0, y0) of a `width`-wide image of `channels` holds
/// `image` upscaled by `scale`, pixel for pixel.
fn assert_cell(
    pixels: &[u8],
    width: u32,
    channels: usize,
    (x0, y0): (u32, u32),
    image: &[u8],
    scale: u32,
) {
    for y in 0..N as u32 * scale {
        for x in 0..N as u32 * scale {
            let at = ((y0 + y) * width + x0 + x) as usize * channels;
            let src = ((y / scale) as usize * N + (x / scale) as usize) * 3;
            assert_eq!(
                &pixels[at..at + 3],
                &image[src..src + 3],
                "pixel ({x}, {y}) of the cell at ({x0}, {y0})"
            );
        }
    }
}

/// The top left corner of cell (`row`, `col`) of the first block.
fn origin(row: u32, col: u32, cell: u32, title: u32) -> (u32, u32) {
    let x = MARGIN + LABEL_WIDTH + col * (cell + GAP);
    let y = MARGIN + title + CAPTION + HEADER + row * (cell + GAP);
    (x, y)
}

#[test]
fn strips_are_sized_by_the_layout_and_hold_the_frames_upscaled() {
    for scale in [1, 3] {
        let params = VideoFiguresParams { scale, ..Default::default() };
        let out = run(&params, inputs());
        let (w, h, rgb) = decode(file(&out, "strips"));
        let cell = N as u32 * scale;
        // Rows: truth, multi_cdna, single_dna; columns: the context and 3 steps; the first
        // three of the four sequences.
        let (rows, cols, blocks) = (3, 1 + u32::from(STEPS), 3);
        assert_eq!(w, 2 * MARGIN + LABEL_WIDTH + span(cols, cell));
        let block = CAPTION + HEADER + span(rows, cell);
        assert_eq!(h, 2 * MARGIN + blocks * block + (blocks - 1) * BLOCK_GAP);
        // Sequence 0: the truth at step 1 (t 2), the context in every row, multi_cdna at
        // step 2 and single_dna at step 3.
        assert_cell(&rgb, w, 3, origin(0, 1, cell, 0), &image(0, 2, 0), scale);
        for row in 0..rows {
            assert_cell(&rgb, w, 3, origin(row, 0, cell, 0), &image(0, CONTEXT, 0), scale);
        }
        assert_cell(&rgb, w, 3, origin(1, 2, cell, 0), &image(0, 3, 1), scale);
        assert_cell(&rgb, w, 3, origin(2, 3, cell, 0), &image(0, 4, 2), scale);
        // Sequence 2's block, the third: its truth at step 3 (t 4).
        let (x, y) = origin(0, 3, cell, 0);
        assert_cell(&rgb, w, 3, (x, y + 2 * (block + BLOCK_GAP)), &image(2, 4, 0), scale);
    }
}

#[test]
fn strips_of_chosen_sequences_under_a_title() {
    let params = VideoFiguresParams {
        sequences: vec![3],
        title: "predictions".into(),
        ..Default::default()
    };
    let (w, h, rgb) = decode(file(&run(&params, inputs()), "strips"));
    let cell = 2 * N as u32;
    assert_eq!(h, 2 * MARGIN + sheet::TITLE + CAPTION + HEADER + span(3, cell));
    assert_cell(&rgb, w, 3, origin(0, 1, cell, sheet::TITLE), &image(3, 2, 0), 2);
    let err = run_err(&VideoFiguresParams { sequences: vec![9], ..Default::default() }, inputs());
    assert!(err.contains("sequence 9") && err.contains("sequences: 0, 1, 2, 3"), "{err}");
}

#[test]
fn a_missing_prediction_leaves_an_empty_cell() {
    // multi_cdna predicts sequence 0 only.
    let mut p = predictions_table(1, &[("multi_cdna", TRUE)]);
    let single = predictions_table(2, &[("single_dna", TRUE)]);
    p = arrow::compute::concat_batches(&p.schema(), &[p.clone(), single]).unwrap();
    let params = VideoFiguresParams { scale: 1, ..Default::default() };
    let out = run(&params, inputs_of(metrics_table(&["single_dna"]), p, frames_table(2)));
    let (w, _, rgb) = decode(file(&out, "strips"));
    let block = CAPTION + HEADER + span(3, N as u32);
    let (x, y) = origin(1, 1, N as u32, 0);
    let at = ((y + block + BLOCK_GAP + 3) * w + x + 3) as usize * 3;
    let e = sheet::EMPTY;
    assert_eq!(&rgb[at..at + 3], &[e.0, e.1, e.2]);
}

#[test]
fn the_probes_figure_stacks_truth_over_each_probe() {
    let params = VideoFiguresParams { sequences: vec![1, 2], ..Default::default() };
    let (w, h, rgb) = decode(file(&run(&params, inputs()), "probes"));
    let cell = 2 * N as u32;
    let block = CAPTION + HEADER + span(4, cell);
    assert_eq!(w, 2 * MARGIN + LABEL_WIDTH + span(1 + u32::from(STEPS), cell));
    assert_eq!(h, 2 * MARGIN + 2 * block + BLOCK_GAP);
    // Sequence 1: truth, then true, reversed and double, at step 2 (t 3).
    for (row, salt) in [(0, 0), (1, 2), (2, 3), (3, 4)] {
        assert_cell(&rgb, w, 3, origin(row, 2, cell, 0), &image(1, 3, salt), 2);
    }
}

#[test]
fn the_probes_figure_says_so_when_there_are_only_true_probes() {
    let p = predictions_table(2, &[("multi_cdna", TRUE), ("single_dna", TRUE)]);
    let out = run(&Default::default(), inputs_of(metrics_table(&["identity"]), p, frames_table(2)));
    let (w, h, rgb) = decode(file(&out, "probes"));
    assert_eq!((w, h), NOTICE_SIZE);
    assert!(rgb.chunks_exact(3).any(|p| p[0] < 100), "the note has text");
    let p = predictions_table(1, &[("single_dna", TRUE)]);
    let f = frames_table(1);
    let (pv, fv) = (PredictionsView::new(&p).unwrap(), FramesView::new(&f).unwrap());
    let index = Index::new(&pv, &fv).unwrap();
    let message = probes_message(&index, "single_dna").unwrap();
    assert!(message.contains("no other probe than `true`"), "{message}");
    let message = probes_message(&index, "multi_dna").unwrap();
    assert!(message.contains("no predictions of model `multi_dna`"), "{message}");
    let p = predictions_table(1, &[("single_dna", ALL)]);
    let pv = PredictionsView::new(&p).unwrap();
    assert_eq!(probes_message(&Index::new(&pv, &fv).unwrap(), "single_dna"), None);
}

/// The GIF's frames as RGBA canvases, with its size and repeat.
fn decode_gif(bytes: &[u8]) -> (u16, u16, gif::Repeat, Vec<(u16, Vec<u8>)>) {
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::RGBA);
    let mut decoder = options.read_info(bytes).unwrap();
    let (w, h) = (decoder.width(), decoder.height());
    let mut frames = Vec::new();
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!((frame.width, frame.height, frame.left, frame.top), (w, h, 0, 0));
        frames.push((frame.delay, frame.buffer.to_vec()));
    }
    (w, h, decoder.repeat(), frames)
}

#[test]
fn the_gif_plays_the_steps_with_truth_beside_each_model() {
    let params = VideoFiguresParams { frame_delay_ms: 250, ..Default::default() };
    let (w, h, repeat, frames) = decode_gif(file(&run(&params, inputs()), "gif"));
    let cell = 2 * N as u32;
    // Columns: truth, multi_cdna, single_dna; rows: the three sequences.
    assert_eq!(u32::from(w), 2 * MARGIN + LABEL_WIDTH + span(3, cell));
    assert_eq!(u32::from(h), 2 * MARGIN + CAPTION + HEADER + span(3, cell));
    assert_eq!(repeat, gif::Repeat::Infinite);
    assert_eq!(frames.len(), usize::from(STEPS));
    for (k, (delay, rgba)) in frames.iter().enumerate() {
        assert_eq!(*delay, 25);
        let t = CONTEXT + 1 + k as u16;
        // Few colors: the palette is exact.
        assert_cell(rgba, u32::from(w), 4, origin(0, 0, cell, 0), &image(0, t, 0), 2);
        assert_cell(rgba, u32::from(w), 4, origin(1, 1, cell, 0), &image(1, t, 1), 2);
        assert_cell(rgba, u32::from(w), 4, origin(2, 2, cell, 0), &image(2, t, 2), 2);
    }
}

#[test]
fn same_inputs_give_the_same_bytes() {
    let params = VideoFiguresParams { title: "figures".into(), ..Default::default() };
    let (a, b) = (run(&params, inputs()), run(&params, inputs()));
    for port in ["curves", "curves_svg", "strips", "probes", "gif"] {
        assert!(!file(&a, port).is_empty(), "{port}");
        assert_eq!(file(&a, port), file(&b, port), "{port}");
    }
}

/// The stroke colors of the SVG's polylines.
fn polyline_strokes(svg: &str) -> Vec<String> {
    svg.split("<polyline")
        .skip(1)
        .filter_map(|e| {
            let e = &e[..e.find('>').unwrap_or(e.len())];
            let start = e.find("stroke=\"")? + 8;
            Some(e[start..start + e[start..].find('"')?].to_string())
        })
        .collect()
}

/// The contents of the SVG's text elements, trimmed.
fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|e| {
            let body = &e[e.find('>')? + 1..e.find("</text>")?];
            Some(body.trim().to_string())
        })
        .collect()
}

fn hex(c: RGBColor) -> String {
    format!("#{:02X}{:02X}{:02X}", c.0, c.1, c.2)
}

#[test]
fn the_curves_name_and_draw_every_model() {
    let out = run(&Default::default(), inputs());
    let svg = String::from_utf8(file(&out, "curves_svg").to_vec()).unwrap();
    for model in ["identity", "multi_cdna", "single_dna"] {
        assert!(texts(&svg).contains(&model.to_string()), "legend entry {model}");
    }
    let strokes = polyline_strokes(&svg);
    // multi_cdna and single_dna in the first two colors (legend swatch and two panels),
    // identity in gray.
    for (color, at_least) in [
        (crate::figure::series_color(0), 3),
        (crate::figure::series_color(1), 3),
        (curves::IDENTITY_COLOR, 3),
    ] {
        let count = strokes.iter().filter(|s| **s == hex(color)).count();
        assert!(count >= at_least, "{} drawn {count} times", hex(color));
    }
    // One model: the second color is nowhere.
    let one = inputs_of(
        metrics_table(&["multi_cdna"]),
        predictions_table(1, &[("multi_cdna", TRUE)]),
        frames_table(1),
    );
    let svg =
        String::from_utf8(file(&run(&Default::default(), one), "curves_svg").to_vec()).unwrap();
    assert!(!polyline_strokes(&svg).contains(&hex(crate::figure::series_color(1))));
    assert_eq!(texts(&svg).iter().filter(|t| t.contains("_dna")).count(), 0);
    assert!(texts(&svg).contains(&"multi_cdna".to_string()));
    let (w, h, _) = decode(file(&run(&Default::default(), inputs()), "curves"));
    assert_eq!(w, curves::WIDTH);
    assert!(h > curves::PANEL_HEIGHT, "{h}");
}

#[test]
fn one_row_of_panels_per_split_unless_filtered() {
    let mut rows = Vec::new();
    for split in ["test_novel", "test_seen"] {
        for step in 1..=2 {
            rows.push(MetricRow {
                model: "single_dna".into(),
                probe: "true".into(),
                split: split.into(),
                step,
                psnr: 20.0,
                ssim: 0.5,
                n: 1,
            });
        }
    }
    let inputs = || {
        inputs_of(
            metrics::to_table(&rows),
            predictions_table(1, &[("single_dna", TRUE)]),
            frames_table(1),
        )
    };
    let (_, both, _) = decode(file(&run(&Default::default(), inputs()), "curves"));
    let params = VideoFiguresParams { split: Some("test_seen".into()), ..Default::default() };
    let (_, one, _) = decode(file(&run(&params, inputs()), "curves"));
    assert_eq!(both - one, curves::PANEL_HEIGHT);
    let params = VideoFiguresParams { split: Some("train".into()), ..Default::default() };
    let err = run_err(&params, inputs());
    assert!(err.contains("split `train`") && err.contains("test_novel, test_seen"), "{err}");
}

#[test]
fn bad_inputs_name_what_is_missing() {
    let err = run_err(
        &Default::default(),
        inputs_of(
            metrics_table(&[]),
            predictions_table(1, &[("single_dna", TRUE)]),
            frames_table(1),
        ),
    );
    assert!(err.contains("input `metrics`") && err.contains("no rows"), "{err}");
    // Frames of sequences 0..3 with only 3 frames each: step 2 needs t 3.
    let short = {
        let seqs: Vec<(u32, Vec<Frame>)> = (0..4)
            .map(|seq| {
                let frames = (0..3)
                    .map(|t| Frame {
                        image: image(seq, t, 0),
                        state: [0.0; 5],
                        action: [0.0; 5],
                        objects: Vec::new(),
                    })
                    .collect();
                (seq, frames)
            })
            .collect();
        frames::to_table(N, "test_seen", &seqs, BTreeMap::new())
    };
    let [m, p, _] = inputs();
    let err = run_err(&Default::default(), [m, p, ("frames".into(), Artifact::Table(short))]);
    assert!(err.contains("input `frames`") && err.contains("(seq_id 0, t 3)"), "{err}");
    // Two models predicting different frames at one step.
    let mut rows = Vec::new();
    for (model, t) in [("a", 2), ("b", 3)] {
        rows.push(Prediction {
            model: model.into(),
            probe: "true".into(),
            seq_id: 0,
            context_t: CONTEXT,
            t,
            step: 1,
            image: image(0, t, 1),
        });
    }
    let err = run_err(
        &Default::default(),
        inputs_of(metrics_table(&["a"]), predictions::to_table(N, &rows), frames_table(1)),
    );
    assert!(err.contains("input `predictions`") && err.contains("separate"), "{err}");
}

#[test]
fn params_resolve_with_defaults_and_are_validated() {
    let registry = crate::registry();
    let stage = registry.get("video_figures").expect("registered");
    assert!(stage.resolve(&serde_json::json!({ "scale": 3, "sequences": [1] })).is_ok());
    assert!(stage.resolve(&serde_json::json!({ "scal": 3 })).is_err());
    let d = VideoFiguresParams::default();
    assert_eq!((d.scale, d.frame_delay_ms, d.probe_model.as_str()), (2, 300, "single_dna"));
    assert!(VideoFigures::validate(&d).is_ok());
    for bad in [
        VideoFiguresParams { scale: 0, ..Default::default() },
        VideoFiguresParams { scale: 17, ..Default::default() },
        VideoFiguresParams { frame_delay_ms: 5, ..Default::default() },
    ] {
        assert!(VideoFigures::validate(&bad).is_err(), "{bad:?}");
    }
}
