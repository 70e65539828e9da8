//! Tests of `vaegan_figures`: the frames picked, the sheet's size from the layout constants, its
//! cells holding exactly the frames and the generator's output (computed here directly from the
//! encoder and generator), the order of the checkpoints, determinism, and the errors.

use arrow::record_batch::RecordBatch;
use serde_json::json;
use visuomotor::model::vaegan::layers::Pass;

use super::*;
use crate::figure::testing::{decode_png, file};
use crate::sheet::{BLOCK_GAP, CAPTION, GAP, HEADER, LABEL_WIDTH, MARGIN, TITLE};
use crate::visuomotor::testing::{pipeline, run};

fn table(a: &Artifact) -> &RecordBatch {
    match a {
        Artifact::Table(t) => t,
        other => panic!("not a table: {other:?}"),
    }
}

fn bytes(a: &Artifact) -> &[u8] {
    match a {
        Artifact::File(b) => b,
        other => panic!("not a file: {other:?}"),
    }
}

fn figures(
    params: serde_json::Value,
    inputs: Vec<(&str, Artifact)>,
) -> Result<Outputs, StageError> {
    run("vaegan_figures", params, inputs)
}

/// A second checkpoint, other than the pipeline's: the baseline without attention.
fn baseline(demos: &Artifact) -> Artifact {
    let params = json!({"gan": "acgan", "attention": "none", "width": 0.25, "latent": 6,
        "iterations": 3, "batch_size": 4});
    run("train_vaegan", params, vec![("demos", demos.clone())])
        .unwrap()
        .remove("checkpoint")
        .unwrap()
}

/// `checkpoint` with its generator's output layer scaled up: an untrained generator draws a
/// flat gray, this one colors that vary from pixel to pixel (the test checkpoints are acgan, so
/// no spectral norm undoes the scale).
fn vivid(checkpoint: &Artifact) -> Artifact {
    let m = VaeGan::from_bytes(bytes(checkpoint), &Device::Cpu).unwrap();
    let (_, out) = m.vars().into_iter().find(|(n, _)| n == "generator.out.weight").unwrap();
    out.set(&(out.as_tensor() * 300.0).unwrap()).unwrap();
    Artifact::File(m.to_bytes().unwrap())
}

/// G(μ) of the frames at `rows`, computed here: the encoder's mean through the generator in
/// evaluation mode, channels 0–2 and 3–5 as 8-bit HWC images.
fn direct(checkpoint: &[u8], set: &FrameSet, rows: &[usize]) -> (Vec<Vec<u8>>, Vec<Vec<u8>>) {
    let mut m = VaeGan::from_bytes(checkpoint, &Device::Cpu).unwrap();
    let b = set.batch(rows, m.config.objects, m.config.colours, &Device::Cpu).unwrap();
    let (mu, _) = m.encoder.forward(&b.frames, &b.one_hots, Pass::EVAL).unwrap();
    let out = m.generator.forward(&mu, &b.one_hots, Pass::EVAL).unwrap();
    let (n, _, s, _) = out.dims4().unwrap();
    let flat = out.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let flat = &flat;
    let image = |k: usize, first: usize| -> Vec<u8> {
        (0..s * s)
            .flat_map(|p| {
                (first..first + 3).map(move |c| {
                    let x = flat[((k * 6 + c) * s * s) + p];
                    ((x + 1.0) * 127.5).round().clamp(0.0, 255.0) as u8
                })
            })
            .collect()
    };
    ((0..n).map(|k| image(k, 0)).collect(), (0..n).map(|k| image(k, 3)).collect())
}

/// Checks that the square of `n·scale` pixels at `origin` holds the `n×n` `image` upscaled.
fn assert_cell(rgb: &[u8], width: u32, origin: (u32, u32), image: &[u8], n: usize, scale: u32) {
    for y in 0..n as u32 * scale {
        for x in 0..n as u32 * scale {
            let at = ((origin.1 + y) * width + origin.0 + x) as usize * 3;
            let src = ((y / scale) as usize * n + (x / scale) as usize) * 3;
            assert_eq!(&rgb[at..at + 3], &image[src..src + 3], "pixel ({x}, {y}) at {origin:?}");
        }
    }
}

#[test]
fn frames_are_spread_over_the_demonstrations_and_over_time() {
    let (demos, _, _) = pipeline();
    let view = DemosView::new(table(&demos)).unwrap();
    // Two demonstrations (pick and push), each of its own length.
    let ids: std::collections::BTreeSet<u32> = (0..view.len()).map(|r| view.demo_id(r)).collect();
    assert_eq!(ids.len(), 2);
    let len = |id: u32| (0..view.len()).filter(|&r| view.demo_id(r) == id).count();
    let (first, second) = (*ids.first().unwrap(), *ids.last().unwrap());
    let picked: Vec<(u32, u16)> =
        pick_frames(&view, 4).iter().map(|&r| (view.demo_id(r), view.t(r))).collect();
    let at = |k: usize, l: usize| ((2 * k + 1) * l / 8) as u16;
    assert_eq!(
        picked,
        [
            (first, at(0, len(first))),
            (first, at(1, len(first))),
            (second, at(2, len(second))),
            (second, at(3, len(second))),
        ]
    );
    // More frames than the table has: each row at most once.
    let all = pick_frames(&view, view.len() + 5);
    let unique: std::collections::BTreeSet<usize> = all.iter().copied().collect();
    assert_eq!(unique.len(), all.len());
    assert!(all.len() <= view.len() && all.len() > view.len() / 2, "{}", all.len());
}

#[test]
fn cells_hold_the_frames_and_the_generators_output_exactly() {
    let (demos, vaegan, _) = pipeline();
    let none = vivid(&baseline(&demos));
    let (frames, scale) = (3usize, 2u32);
    let params = json!({"frames": frames, "scale": scale, "order": ["b"], "title": "recon",
        "labels": {"b": "acgan, attention: none"}});
    let inputs = vec![("demos", demos.clone()), ("a", vaegan.clone()), ("b", none.clone())];
    let out = figures(params.clone(), inputs.clone()).unwrap();
    let png = file(&out, "reconstructions");
    assert_eq!(png, file(&figures(params, inputs).unwrap(), "reconstructions"), "deterministic");
    let (w, h, rgb) = decode_png(png);

    let view = DemosView::new(table(&demos)).unwrap();
    let set = to_frame_set(&view, AttentionName::Teacher).unwrap();
    let rows = pick_frames(&view, frames);
    assert_eq!(rows.len(), frames);
    let n = view.resolution;
    let cell = n as u32 * scale;
    let span = |k: u32| k * cell + (k - 1) * GAP;
    // Blocks: the frames (with column labels), then `b` (first by `order`) and `a`.
    let heights = [CAPTION + HEADER + span(2), CAPTION + span(2), CAPTION + span(2)];
    assert_eq!(w, 2 * MARGIN + LABEL_WIDTH + span(frames as u32));
    assert_eq!(h, 2 * MARGIN + TITLE + heights.iter().sum::<u32>() + 2 * BLOCK_GAP);
    let origin = |block: usize, row: u32, col: usize| {
        let top: u32 = MARGIN + TITLE + heights[..block].iter().map(|h| h + BLOCK_GAP).sum::<u32>();
        let header = if block == 0 { HEADER } else { 0 };
        let x = MARGIN + LABEL_WIDTH + col as u32 * (cell + GAP);
        (x, top + CAPTION + header + row * (cell + GAP))
    };
    let (b_masked, b_full) = direct(bytes(&none), &set, &rows);
    let (a_masked, a_full) = direct(bytes(&vaegan), &set, &rows);
    assert_ne!(a_full, b_full, "the two checkpoints draw differently");
    for image in b_masked.iter().chain(&b_full) {
        let colors: std::collections::BTreeSet<&u8> = image.iter().collect();
        assert!(colors.len() > 20, "{} values", colors.len());
    }
    for (col, &row) in rows.iter().enumerate() {
        assert_cell(&rgb, w, origin(0, 0, col), view.image(row), n, scale);
        let masked = view.masked_image(row, crate::visuomotor::train_vaegan::ATTENTION_THRESHOLD);
        assert_ne!(masked, view.image(row));
        assert_cell(&rgb, w, origin(0, 1, col), &masked, n, scale);
        assert_cell(&rgb, w, origin(1, 0, col), &b_masked[col], n, scale);
        assert_cell(&rgb, w, origin(1, 1, col), &b_full[col], n, scale);
        assert_cell(&rgb, w, origin(2, 0, col), &a_masked[col], n, scale);
        assert_cell(&rgb, w, origin(2, 1, col), &a_full[col], n, scale);
    }
}

#[test]
fn bad_inputs_and_parameters_are_errors_that_name_them() {
    let (demos, vaegan, latents) = pipeline();
    let e = figures(
        json!({"labels": {"c": "?"}}),
        vec![("demos", demos.clone()), ("a", vaegan.clone())],
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`labels` names checkpoint `c`"), "{e}");
    let e = figures(json!({}), vec![("demos", demos.clone())]).unwrap_err().to_string();
    assert!(e.contains("no checkpoint connected"), "{e}");
    let e = figures(json!({}), vec![("demos", demos.clone()), ("lat", latents)])
        .unwrap_err()
        .to_string();
    assert!(e.contains("lat") && e.contains("got a table"), "{e}");
    let e = figures(json!({}), vec![("demos", demos), ("text", Artifact::File(b"no".to_vec()))])
        .unwrap_err()
        .to_string();
    assert!(e.contains("text"), "{e}");
    // Demonstrations of 16×16 for a model of 32×32.
    let small = run(
        "pick_sim",
        json!({"tasks": ["pick"], "objects": ["box"], "colours": ["red"], "demos_per_pair": 1,
            "resolution": 16, "disturbed": 0.0}),
        vec![],
    )
    .unwrap()
    .remove("demos")
    .unwrap();
    let e = figures(json!({}), vec![("demos", small), ("sagan", vaegan)]).unwrap_err().to_string();
    assert!(e.contains("sagan") && e.contains("32×32") && e.contains("16×16"), "{e}");
    for (bad, path) in [(json!({"frames": 0}), "frames"), (json!({"scale": 17}), "scale")] {
        let p: VaeGanFiguresParams = serde_json::from_value(bad).unwrap();
        assert_eq!(VaeGanFigures::validate(&p).unwrap_err().path, path);
    }
    assert!(VaeGanFigures::validate(&VaeGanFiguresParams::default()).is_ok());
}
