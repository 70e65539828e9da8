//! `conv3d::matmul` against a naive triple loop, for row-major and transposed operands, both
//! cut directions (m ≥ n and m < n) and chunk-crossing sizes; its gradients against the same
//! products, and only for the operands that take one.

use candle_core::{DType, Device, Tensor, Var};

fn random(rows: usize, cols: usize, seed: u64, dtype: DType) -> Tensor {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    let v: Vec<f64> = (0..rows * cols)
        .map(|_| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect();
    Tensor::from_vec(v, (rows, cols), &Device::Cpu).unwrap().to_dtype(dtype).unwrap()
}

fn naive(a: &Tensor, b: &Tensor) -> Vec<f64> {
    let a: Vec<Vec<f64>> = a.to_dtype(DType::F64).unwrap().to_vec2().unwrap();
    let b: Vec<Vec<f64>> = b.to_dtype(DType::F64).unwrap().to_vec2().unwrap();
    let (m, k, n) = (a.len(), b.len(), b[0].len());
    let mut c = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            c[i * n + j] = (0..k).map(|l| a[i][l] * b[l][j]).sum();
        }
    }
    c
}

fn flat(t: &Tensor) -> Vec<f64> {
    t.to_dtype(DType::F64).unwrap().flatten_all().unwrap().to_vec1().unwrap()
}

fn close(got: &[f64], want: &[f64], tol: f64, what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() <= tol * (1.0 + w.abs()), "{what}: {g} vs {w}");
    }
}

#[test]
fn matmul_matches_the_naive_product() {
    for dtype in [DType::F64, DType::F32] {
        let tol = if dtype == DType::F64 { 1e-12 } else { 1e-4 };
        for (m, k, n) in [(130, 7, 3), (3, 9, 150), (1, 5, 1), (65, 64, 65), (2, 300, 2)] {
            let a = random(m, k, (m * k) as u64, dtype);
            let b = random(k, n, (k * n + 1) as u64, dtype);
            let want = naive(&a, &b);
            close(&flat(&conv3d::matmul(&a, &b).unwrap()), &want, tol, "row-major");
            // The same values as transposed views.
            let at = a.t().unwrap().contiguous().unwrap().t().unwrap();
            let bt = b.t().unwrap().contiguous().unwrap().t().unwrap();
            assert!(!at.is_contiguous() || m == 1 || k == 1);
            close(&flat(&conv3d::matmul(&at, &bt).unwrap()), &want, tol, "transposed views");
        }
    }
}

#[test]
fn matmul_gradients_and_only_the_needed_ones() {
    let (m, k, n) = (70, 6, 5);
    let a = Var::from_tensor(&random(m, k, 1, DType::F64)).unwrap();
    let b = Var::from_tensor(&random(k, n, 2, DType::F64)).unwrap();
    let r = random(m, n, 3, DType::F64);
    let loss =
        |a: &Tensor, b: &Tensor| conv3d::matmul(a, b).unwrap().mul(&r).unwrap().sum_all().unwrap();
    let grads = loss(a.as_tensor(), b.as_tensor()).backward().unwrap();
    // d/da Σ r⊙(ab) = r·bᵀ, d/db = aᵀ·r.
    let want_a = naive(&r, &b.as_tensor().t().unwrap().contiguous().unwrap());
    let want_b = naive(&a.as_tensor().t().unwrap().contiguous().unwrap(), &r);
    close(&flat(grads.get(a.as_tensor()).unwrap()), &want_a, 1e-12, "grad a");
    close(&flat(grads.get(b.as_tensor()).unwrap()), &want_b, 1e-12, "grad b");
    // A detached operand gets no gradient computed (candle's own matmul computes and stores one).
    let bd = b.as_detached_tensor();
    let grads = loss(a.as_tensor(), &bd).backward().unwrap();
    assert!(grads.get(a.as_tensor()).is_some());
    assert!(grads.get(&bd).is_none());
    let candle = a.as_tensor().matmul(&bd).unwrap().mul(&r).unwrap().sum_all().unwrap();
    assert!(candle.backward().unwrap().get(&bd).is_some(), "the contrast no longer holds");
}
