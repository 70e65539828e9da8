//! The pipeline shapes of the benchmarks, built from the test kinds (`constant`, `add`, `sum`):
//! a chain of `n` stages, and a fan-out of one root, `n − 2` leaves and one stage summing them.
//! Shared by `bench_noop` and `bench_report`.

/// `s0` (constant) → `s1` → … → `s{n-1}` (add).
pub fn chain(n: usize) -> String {
    let mut s = String::from(
        "name: chain\nseed: 1\nstages:\n  s0: { kind: constant, with: { value: 1, rows: 100 } }\n",
    );
    for i in 1..n {
        s.push_str(
            &format!(
                "  s{i}: {{ kind: add, inputs: {{ a: s{}.sum }}, with: {{ offset: {i} }} }}\n",
                i - 1
            )
            .replace("s0.sum", "s0.value"),
        );
    }
    s
}

/// `root` (constant) → `leaf0` … `leaf{n-3}` (add) → `total` (sum).
pub fn fan(n: usize) -> String {
    let mut s = String::from(
        "name: fan\nseed: 1\nstages:\n  root: { kind: constant, with: { value: 1, rows: 100 } }\n",
    );
    let leaves = n - 2;
    for i in 0..leaves {
        s.push_str(&format!(
            "  leaf{i}: {{ kind: add, inputs: {{ a: root.value }}, with: {{ offset: {i} }} }}\n"
        ));
    }
    s.push_str("  total:\n    kind: sum\n    inputs:\n");
    for i in 0..leaves {
        s.push_str(&format!("      t{i}: leaf{i}.sum\n"));
    }
    s
}
