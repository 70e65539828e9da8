//! The `render` stage kind: a PNG grid of flat-shaded thumbnails of the first meshes of a
//! meshes artifact, like the paper's figures 4 and 7 (see `geometry::render`).

use engine::{Artifact, Context, Outputs, ParamError, Port, StageError, StageKind};
use geometry::render::{grid, Image, RenderConfig};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::artifacts::{meshes, FIGURE, MESHES};

/// The `render` kind.
pub struct Render;

/// The `with:` block of `render`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RenderParams {
    /// Thumbnails per row.
    pub columns: u32,
    /// Thumbnail side in pixels (16 to 1024).
    pub size: u32,
    /// Render at most this many meshes, the first ones in row order.
    pub max_objects: u32,
    /// Camera azimuth around +z, in degrees.
    pub azimuth: f32,
    /// Camera elevation above the xy-plane, in degrees.
    pub elevation: f32,
}

impl Default for RenderParams {
    fn default() -> Self {
        let c = RenderConfig::default();
        Self {
            columns: 8,
            size: c.size as u32,
            max_objects: 64,
            azimuth: c.azimuth,
            elevation: c.elevation,
        }
    }
}

impl StageKind for Render {
    type Params = RenderParams;
    const KIND: &'static str = "render";
    const VERSION: u32 = 1;
    const DOC: &'static str =
        "a PNG grid of shaded mesh thumbnails, like the paper's figures 4 and 7";
    const INPUTS: &'static [Port] = &[Port::new("meshes", MESHES, "the meshes to draw")];
    const OUTPUTS: &'static [Port] =
        &[Port::new("figure", FIGURE, "PNG, thumbnails left to right, top to bottom in row order")];

    fn validate(p: &RenderParams) -> Result<(), ParamError> {
        if p.columns == 0 || p.columns > 256 {
            return Err(ParamError::new("columns", format!("must be 1 to 256, got {}", p.columns)));
        }
        if !(16..=1024).contains(&p.size) {
            return Err(ParamError::new("size", format!("must be 16 to 1024, got {}", p.size)));
        }
        if p.max_objects == 0 || p.max_objects > 4096 {
            return Err(ParamError::new(
                "max_objects",
                format!("must be 1 to 4096, got {}", p.max_objects),
            ));
        }
        for (path, v) in [("azimuth", p.azimuth), ("elevation", p.elevation)] {
            if !v.is_finite() {
                return Err(ParamError::new(path, "must be a finite number of degrees"));
            }
        }
        Ok(())
    }

    fn run(p: &RenderParams, ctx: &Context) -> Result<Outputs, StageError> {
        let input = meshes::from_table(ctx.table("meshes")?).map_err(|e| e.at_port("meshes"))?;
        let config = RenderConfig {
            size: p.size as usize,
            columns: p.columns as usize,
            azimuth: p.azimuth,
            elevation: p.elevation,
            ..RenderConfig::default()
        };
        let shown: Vec<&geometry::Mesh> =
            input.iter().take(p.max_objects as usize).map(|(_, m)| m).collect();
        let image = grid(&shown, &config);
        Ok(Outputs::from([("figure".to_string(), Artifact::File(encode_png(&image)?))]))
    }
}

/// The image as PNG bytes (fixed settings: the same image always gives the same bytes).
pub fn encode_png(image: &Image) -> Result<Vec<u8>, StageError> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, image.width as u32, image.height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let mut writer = encoder.write_header().map_err(StageError::other)?;
    writer.write_image_data(&image.rgb).map_err(StageError::other)?;
    writer.finish().map_err(StageError::other)?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use geometry::Mesh;

    #[test]
    fn renders_a_png_of_the_expected_size() {
        let tetra = Mesh {
            vertices: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            faces: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        };
        let rows: Vec<(u32, Mesh)> = (0..5).map(|i| (i, tetra.clone())).collect();
        let ctx = Context::for_test(
            [("meshes".to_string(), Artifact::Table(meshes::to_table(&rows)))],
            0,
        );
        let registry = crate::registry();
        let stage = registry.get("render").unwrap();
        let params = stage
            .resolve(&serde_json::json!({ "columns": 2, "size": 32, "max_objects": 3 }))
            .unwrap();
        let out = stage.run(&params, &ctx).unwrap();
        let Artifact::File(bytes) = &out["figure"] else { panic!("not a file") };
        let decoder = png::Decoder::new(std::io::Cursor::new(bytes.as_slice()));
        let reader = decoder.read_info().unwrap();
        let info = reader.info();
        // 2 columns, 2 rows of 32-pixel thumbnails with 4-pixel gaps.
        assert_eq!((info.width, info.height), (4 + 2 * 36, 4 + 2 * 36));
        assert_eq!(stage.resolve(&serde_json::json!({ "size": 8 })).unwrap_err().path, "size");
    }
}
