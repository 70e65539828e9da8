//! Writes results folders like a pipeline's `outputs:` from the `histogram` and `summary` kinds,
//! run on the numpy fixture series (grasp-quality-like and component-count-like):
//!
//! ```text
//! cargo run -p stages --example write_results -- /tmp/results
//! python3 tools/check_results.py /tmp/results/grasp
//! python3 tools/check_results.py /tmp/results/components
//! ```
//!
//! Each folder gets `histogram.png`, `histogram.svg`, `bins.parquet`, `summary.parquet` and one
//! `scores_<series>.parquet` per series. Tables are written with zstd and fixed properties.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{Float64Array, UInt32Array};
use arrow::datatypes::{DataType, Field, Schema};
use arrow::record_batch::RecordBatch;
use engine::{Artifact, Context, StageKind};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use stages::histogram::{Histogram, HistogramParams};
use stages::summary::{Summary, SummaryParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args().nth(1).ok_or("usage: write_results OUT_DIR")?;
    let fixture: serde_json::Value =
        serde_json::from_str(include_str!("../fixtures/series_numpy.json"))?;
    let series = |name: &str| -> Vec<f64> {
        let bits = fixture["series"][name]["bits"].as_array().cloned().unwrap_or_default();
        bits.iter().filter_map(|b| b.as_u64()).map(f64::from_bits).collect()
    };
    let grasp = HistogramParams {
        title: "Grasp quality of generated objects".into(),
        xlabel: "mean robust grasp quality".into(),
        labels: BTreeMap::from([
            ("pg".to_string(), "policy gradient".to_string()),
            ("plain".to_string(), "plain GAN".to_string()),
        ]),
        ..Default::default()
    };
    let mut with_nan = series("pg");
    with_nan.extend([f64::NAN, f64::NAN]);
    write_folder(
        &Path::new(&out).join("grasp"),
        &[("pg", with_nan), ("plain", series("plain"))],
        &grasp,
    )?;
    let components = HistogramParams {
        bins: 31,
        range: Some([-0.5, 30.5]),
        title: "Connected components of generated objects".into(),
        xlabel: "components".into(),
        ..Default::default()
    };
    write_folder(
        &Path::new(&out).join("components"),
        &[("pg", series("comp_pg")), ("plain", series("comp_plain"))],
        &components,
    )?;
    println!("wrote {out}/grasp and {out}/components");
    Ok(())
}

fn write_folder(
    dir: &Path,
    series: &[(&str, Vec<f64>)],
    histogram: &HistogramParams,
) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(dir)?;
    let tables: Vec<(String, RecordBatch)> =
        series.iter().map(|(name, v)| (name.to_string(), scores(v))).collect();
    let ctx =
        Context::for_test(tables.iter().map(|(n, t)| (n.clone(), Artifact::Table(t.clone()))), 0);
    for (name, table) in &tables {
        write_parquet(&dir.join(format!("scores_{name}.parquet")), table)?;
    }
    let summary = SummaryParams { reference: Some("plain".into()), ..Default::default() };
    let outputs = Summary::run(&summary, &ctx)?.into_iter().chain(Histogram::run(histogram, &ctx)?);
    for (port, artifact) in outputs {
        match artifact {
            Artifact::Table(t) => write_parquet(&dir.join(format!("{port}.parquet")), &t)?,
            Artifact::File(bytes) => {
                let name = if port == "svg" { "histogram.svg" } else { "histogram.png" };
                std::fs::write(dir.join(name), bytes)?;
            }
        }
    }
    Ok(())
}

fn scores(values: &[f64]) -> RecordBatch {
    let schema = Schema::new(vec![
        Field::new("id", DataType::UInt32, false),
        Field::new("score", DataType::Float64, true),
    ]);
    let ids = UInt32Array::from_iter_values(0..values.len() as u32);
    RecordBatch::try_new(
        Arc::new(schema),
        vec![Arc::new(ids), Arc::new(Float64Array::from(values.to_vec()))],
    )
    .expect("the columns match the schema")
}

fn write_parquet(path: &Path, table: &RecordBatch) -> Result<(), Box<dyn std::error::Error>> {
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3)?))
        .set_created_by("pipeline".into())
        .build();
    let file = std::fs::File::create(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut writer = ArrowWriter::try_new(file, table.schema(), Some(props))?;
    writer.write(table)?;
    writer.close()?;
    Ok(())
}
