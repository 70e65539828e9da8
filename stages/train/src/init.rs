//! Seeded initialization keyed by variable name: a variable's initial values are the draws of
//! the stream `("init/<name>", 0)` of the stage seed, so they depend on the seed and the name
//! only — not on the order in which a model creates its variables, nor on the thread count.

use candle_core::{DType, Device, Result, Tensor, Var};

use crate::rng;

/// Creates variables with their seeded initial values and records them by name, in creation
/// order (the order optimizers and checkpoints list them in).
pub struct Init<'a> {
    pub seed: u64,
    pub device: &'a Device,
    pub vars: Vec<(String, Var)>,
}

impl<'a> Init<'a> {
    pub fn new(seed: u64, device: &'a Device) -> Self {
        Self { seed, device, vars: Vec::new() }
    }

    /// A variable of `shape` drawn from N(mean, std²) on the stream `("init/<name>", 0)`.
    pub fn normal(&mut self, name: &str, shape: &[usize], mean: f32, std: f32) -> Result<Var> {
        let n = shape.iter().product();
        let values =
            rng::normal(&mut rng::stream(self.seed, &format!("init/{name}"), 0), n, mean, std);
        self.add(name, Tensor::from_vec(values, shape, self.device)?)
    }

    /// A variable of `shape` filled with `value`.
    pub fn constant(&mut self, name: &str, shape: &[usize], value: f32) -> Result<Var> {
        let t = (Tensor::ones(shape, DType::F32, self.device)? * value as f64)?;
        self.add(name, t)
    }

    /// `t` as a variable named `name`.
    pub fn add(&mut self, name: &str, t: Tensor) -> Result<Var> {
        let v = Var::from_tensor(&t)?;
        self.vars.push((name.to_string(), v.clone()));
        Ok(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_depend_on_seed_and_name_not_on_order() {
        let dev = Device::Cpu;
        let values = |v: &Var| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let mut a = Init::new(3, &dev);
        let a1 = a.normal("x.weight", &[4, 2], 0.0, 0.02).unwrap();
        let a2 = a.normal("y.weight", &[3], 1.0, 0.02).unwrap();
        let mut b = Init::new(3, &dev);
        let b2 = b.normal("y.weight", &[3], 1.0, 0.02).unwrap();
        let b1 = b.normal("x.weight", &[4, 2], 0.0, 0.02).unwrap();
        assert_eq!(values(&a1), values(&b1));
        assert_eq!(values(&a2), values(&b2));
        assert_ne!(values(&a1)[..3], values(&a2)[..]);
        let mut c = Init::new(4, &dev);
        assert_ne!(values(&c.normal("x.weight", &[4, 2], 0.0, 0.02).unwrap()), values(&a1));
        let names: Vec<&str> = a.vars.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["x.weight", "y.weight"]);
        let k = a.constant("x.bias", &[2], -1.0).unwrap();
        assert_eq!(values(&k), [-1.0, -1.0]);
    }
}
