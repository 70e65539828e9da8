//! Sheets of frames, for every figure of images (`video_figures`' strips and probes,
//! `vaegan_figures`' reconstructions): blocks of labeled rows and columns of images, each image
//! upscaled with nearest neighbour and copied pixel for pixel, so that a cell of the PNG holds
//! exactly the image's colors; a text-only [`Notice`]; and sheets as the frames of an animated
//! GIF.
//!
//! The layout, from the top: [`MARGIN`], the title ([`TITLE`] high, when there is one), then
//! per block its caption ([`CAPTION`]), its column labels ([`HEADER`], none for a block without
//! column labels) and its rows of cells `n·scale` square, [`GAP`] apart, blocks [`BLOCK_GAP`]
//! apart, and [`MARGIN`] at the bottom. From the left: [`MARGIN`], the row labels
//! ([`LABEL_WIDTH`]), the cells, [`MARGIN`].

use engine::StageError;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::figure::{fitted_size, Drawing};

pub const MARGIN: u32 = 8;
pub const TITLE: u32 = 34;
pub const CAPTION: u32 = 24;
pub const HEADER: u32 = 20;
pub const LABEL_WIDTH: u32 = 150;
pub const GAP: u32 = 4;
pub const BLOCK_GAP: u32 = 12;
/// The color of a cell without an image.
pub const EMPTY: RGBColor = RGBColor(225, 225, 225);
/// NeuQuant's speed (1 best … 30 fastest) for GIF frames of more than 256 colors.
pub const GIF_SPEED: i32 = 10;
/// The size of a [`Notice`].
pub const NOTICE_SIZE: (u32, u32) = (900, 140);

/// A row of cells under a label; `None` draws an empty cell.
pub struct Row<'a> {
    pub label: String,
    pub cells: Vec<Option<&'a [u8]>>,
}

/// Rows under a caption and column labels (none: no header row, the rows follow the caption).
pub struct Block<'a> {
    pub caption: String,
    pub columns: Vec<String>,
    pub rows: Vec<Row<'a>>,
}

/// Blocks of `n×n` RGB images drawn `scale` times larger, one under the other.
pub struct Sheet<'a> {
    pub title: String,
    pub n: usize,
    pub scale: u32,
    pub blocks: Vec<Block<'a>>,
}

impl Sheet<'_> {
    fn cell(&self) -> u32 {
        self.n as u32 * self.scale
    }

    /// The length of `count` cells with gaps between them.
    fn span(&self, count: usize) -> u32 {
        let count = count as u32;
        count * self.cell() + count.saturating_sub(1) * GAP
    }

    fn title_height(&self) -> u32 {
        if self.title.is_empty() {
            0
        } else {
            TITLE
        }
    }

    fn block_height(&self, block: &Block) -> u32 {
        CAPTION + header(block) + self.span(block.rows.len())
    }

    /// The top left corner of cell (`row`, `col`) of `block`, whose top is `top`.
    fn cell_origin(&self, block: &Block, top: u32, row: usize, col: usize) -> (i32, i32) {
        let step = self.cell() + GAP;
        let x = MARGIN + LABEL_WIDTH + col as u32 * step;
        let y = top + CAPTION + header(block) + row as u32 * step;
        (x as i32, y as i32)
    }

    /// One `n×n` image at `origin`, every pixel a `scale`×`scale` square.
    fn draw_image<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        origin: (i32, i32),
        image: &[u8],
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let s = self.scale as i32;
        for (i, p) in image.chunks_exact(3).enumerate() {
            let color = RGBColor(p[0], p[1], p[2]);
            let (x, y) = (origin.0 + (i % self.n) as i32 * s, origin.1 + (i / self.n) as i32 * s);
            for dy in 0..s {
                for dx in 0..s {
                    root.draw_pixel((x + dx, y + dy), &color)?;
                }
            }
        }
        Ok(())
    }

    fn draw_block<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
        block: &Block,
        top: u32,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let cell = self.cell() as i32;
        let caption = TextStyle::from(("sans-serif", 15.0).into_font())
            .pos(Pos::new(HPos::Left, VPos::Center));
        let y = (top + CAPTION / 2) as i32;
        root.draw(&Text::new(block.caption.as_str(), (MARGIN as i32, y), caption))?;
        for (col, label) in block.columns.iter().enumerate() {
            let (x, _) = self.cell_origin(block, top, 0, col);
            let size = fitted_size(root, label, 12.0, 6.0, f64::from(cell.max(1)));
            let style = TextStyle::from(("sans-serif", size).into_font())
                .pos(Pos::new(HPos::Center, VPos::Center));
            let y = (top + CAPTION + HEADER / 2) as i32;
            root.draw(&Text::new(label.as_str(), (x + cell / 2, y), style))?;
        }
        for (r, row) in block.rows.iter().enumerate() {
            let (_, y) = self.cell_origin(block, top, r, 0);
            let size = fitted_size(root, &row.label, 13.0, 7.0, f64::from(LABEL_WIDTH - 10));
            let style = TextStyle::from(("sans-serif", size).into_font())
                .pos(Pos::new(HPos::Right, VPos::Center));
            let x = (MARGIN + LABEL_WIDTH - 6) as i32;
            root.draw(&Text::new(row.label.as_str(), (x, y + cell / 2), style))?;
            for (c, image) in row.cells.iter().enumerate() {
                let origin = self.cell_origin(block, top, r, c);
                match image {
                    Some(image) => self.draw_image(root, origin, image)?,
                    None => {
                        let corner = (origin.0 + cell - 1, origin.1 + cell - 1);
                        root.draw(&Rectangle::new([origin, corner], EMPTY.filled()))?;
                    }
                }
            }
        }
        Ok(())
    }
}

/// The height of a block's column labels: [`HEADER`], or 0 when it has none.
fn header(block: &Block) -> u32 {
    if block.columns.is_empty() {
        0
    } else {
        HEADER
    }
}

impl Drawing for Sheet<'_> {
    fn size(&self) -> (u32, u32) {
        let columns = self.blocks.iter().map(|b| b.columns.len()).max().unwrap_or(0);
        let width = 2 * MARGIN + LABEL_WIDTH + self.span(columns);
        let blocks: u32 = self.blocks.iter().map(|b| self.block_height(b)).sum();
        let gaps = self.blocks.len().saturating_sub(1) as u32 * BLOCK_GAP;
        (width, 2 * MARGIN + self.title_height() + blocks + gaps)
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let (width, _) = self.size();
        if !self.title.is_empty() {
            let size = fitted_size(root, &self.title, 20.0, 9.0, f64::from(width - 2 * MARGIN));
            let style = TextStyle::from(("sans-serif", size).into_font())
                .pos(Pos::new(HPos::Center, VPos::Center));
            let y = (MARGIN + TITLE / 2) as i32;
            root.draw(&Text::new(self.title.as_str(), (width as i32 / 2, y), style))?;
        }
        let mut top = MARGIN + self.title_height();
        for block in &self.blocks {
            self.draw_block(root, block, top)?;
            top += self.block_height(block) + BLOCK_GAP;
        }
        Ok(())
    }
}

/// A figure that only says why there is nothing to draw.
pub struct Notice {
    pub title: String,
    pub message: String,
}

impl Drawing for Notice {
    fn size(&self) -> (u32, u32) {
        NOTICE_SIZE
    }

    fn paint<DB: DrawingBackend>(
        &self,
        root: &DrawingArea<DB, Shift>,
    ) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
        let (w, h) = NOTICE_SIZE;
        let width = f64::from(w - 2 * MARGIN);
        let center = |size: f64| {
            TextStyle::from(("sans-serif", size).into_font())
                .pos(Pos::new(HPos::Center, VPos::Center))
        };
        if !self.title.is_empty() {
            let size = fitted_size(root, &self.title, 20.0, 9.0, width);
            root.draw(&Text::new(self.title.as_str(), (w as i32 / 2, 30), center(size)))?;
        }
        let size = fitted_size(root, &self.message, 16.0, 8.0, width);
        root.draw(&Text::new(
            self.message.as_str(),
            (w as i32 / 2, h as i32 / 2 + 10),
            center(size),
        ))
    }
}

/// Sheets of one size as the frames of a looping GIF, `delay` hundredths of a second each.
pub fn gif(sheets: &[Sheet], delay: u16) -> Result<Vec<u8>, StageError> {
    let Some(first) = sheets.first() else {
        return Err(StageError::failed("no GIF frames: this is a bug in pipeline"));
    };
    let (w, h) = first.size();
    let (Ok(w16), Ok(h16)) = (u16::try_from(w), u16::try_from(h)) else {
        return Err(StageError::failed(format!(
            "the GIF would be {w}x{h} pixels, more than GIF's 65535 a side: draw fewer sequences \
             or a smaller `scale`"
        )));
    };
    let failed = |e: gif::EncodingError| StageError::failed(format!("encoding the GIF: {e}"));
    let mut out = Vec::new();
    {
        let mut encoder = gif::Encoder::new(&mut out, w16, h16, &[]).map_err(failed)?;
        encoder.set_repeat(gif::Repeat::Infinite).map_err(failed)?;
        for sheet in sheets {
            let (pixels, fw, fh) = sheet.rgb("GIF")?;
            if (fw, fh) != (w, h) {
                return Err(StageError::failed(
                    "GIF frames of different sizes: this is a bug in pipeline",
                ));
            }
            let mut frame = gif::Frame::from_rgb_speed(w16, h16, &pixels, GIF_SPEED);
            frame.delay = delay;
            encoder.write_frame(&frame).map_err(failed)?;
        }
        encoder.into_inner().map_err(failed)?;
    }
    Ok(out)
}
