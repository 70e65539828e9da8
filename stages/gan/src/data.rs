//! The training set in memory: objects kept bit-packed (a 10,000-object 32³ set is 40 MB, not
//! the 1.3 GB it would take as f32) or as densities, and unpacked one batch at a time.

use crate::{GanError, Result};

#[derive(Debug)]
enum Store {
    /// `res³/8` bytes per object, least significant bit first, voxel order x + n·(y + n·z).
    Bits(Vec<u8>),
    /// `res³` values per object.
    Dense(Vec<f32>),
}

/// Voxel objects of one resolution.
#[derive(Debug)]
pub struct Dataset {
    resolution: usize,
    count: usize,
    store: Store,
}

impl Dataset {
    /// Objects as concatenated bit-packed grids (`resolution³/8` bytes each).
    pub fn from_bits(resolution: usize, bytes: Vec<u8>) -> Result<Self> {
        let per = (resolution.pow(3)).div_ceil(8);
        if per == 0 || !bytes.len().is_multiple_of(per) {
            return Err(GanError::Data(format!(
                "{} bytes are not a whole number of {resolution}³ grids",
                bytes.len()
            )));
        }
        Self::checked(resolution, bytes.len() / per, Store::Bits(bytes))
    }

    /// Objects as concatenated density grids (`resolution³` values each, in [0, 1]).
    pub fn from_densities(resolution: usize, values: Vec<f32>) -> Result<Self> {
        let per = resolution.pow(3);
        if per == 0 || !values.len().is_multiple_of(per) {
            return Err(GanError::Data(format!(
                "{} values are not a whole number of {resolution}³ grids",
                values.len()
            )));
        }
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(GanError::Data(format!("object {} holds a non-finite density", i / per)));
        }
        Self::checked(resolution, values.len() / per, Store::Dense(values))
    }

    fn checked(resolution: usize, count: usize, store: Store) -> Result<Self> {
        if count == 0 {
            return Err(GanError::Data("the dataset is empty".into()));
        }
        Ok(Self { resolution, count, store })
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn resolution(&self) -> usize {
        self.resolution
    }

    /// The objects at `indices`, as `indices.len()·res³` values in 0…1.
    pub fn batch(&self, indices: &[usize]) -> Vec<f32> {
        let per = self.resolution.pow(3);
        let mut out = Vec::with_capacity(indices.len() * per);
        for &i in indices {
            match &self.store {
                Store::Bits(bytes) => {
                    let bpo = per.div_ceil(8);
                    let obj = &bytes[i * bpo..(i + 1) * bpo];
                    out.extend((0..per).map(|v| ((obj[v / 8] >> (v % 8)) & 1) as f32));
                }
                Store::Dense(values) => out.extend_from_slice(&values[i * per..(i + 1) * per]),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unpacks_bits_lsb_first() {
        // Two 2³ grids: 1 byte each.
        let d = Dataset::from_bits(2, vec![0b0000_0101, 0b1000_0000]).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(
            d.batch(&[1, 0]),
            vec![0., 0., 0., 0., 0., 0., 0., 1., 1., 0., 1., 0., 0., 0., 0., 0.]
        );
    }

    #[test]
    fn refuses_empty_and_ragged() {
        assert!(Dataset::from_bits(8, vec![]).unwrap_err().to_string().contains("empty"));
        assert!(Dataset::from_densities(2, vec![0.5; 9]).is_err());
        assert!(Dataset::from_densities(2, vec![f32::NAN; 8])
            .unwrap_err()
            .to_string()
            .contains("object 0"));
    }
}
