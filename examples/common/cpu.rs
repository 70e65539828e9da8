//! CPU time of the bench process, shared by the bench examples of every crate (`#[path]`).

/// CPU seconds of this process so far (user + system, from `/proc/self/stat`, 10 ms ticks), or
/// NaN where that file does not exist. The machine may be shared, so CPU time is the fair
/// comparison with a peer's `time.process_time()`; wall time is reported as well.
pub fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return f64::NAN };
    let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { return f64::NAN };
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| fields.get(i).and_then(|f| f.parse::<f64>().ok()).unwrap_or(f64::NAN);
    // After the command name: state is field 0, utime field 11, stime field 12.
    (tick(11) + tick(12)) / 100.0
}
