//! The resumable training driver: runs a model's iterations with progress, saves the state to
//! resume from whenever the host says a save is due, and continues an interrupted run from the
//! state it saved, so that the rows and the final state are those of an uninterrupted run.
//!
//! A saved state is [`STATE_MAGIC`], the length of the model's state (u64, little-endian), the
//! model's state ([`Training::save`]: for the GAN its checkpoint), then the log so far
//! ([`Training::encode_log`]: for the stage kinds their log table as Parquet, which keeps every
//! float exactly). The host stores it under the stage's key, so it only ever reaches a run with
//! the same kind version, parameters, inputs and seed; the driver still checks that it fits (it
//! decodes, its log has this run's columns, its iteration and row count agree with this run's
//! range) and otherwise starts over, saying why.
//!
//! Resuming is exact only if an iteration's random draws depend on the seed and the iteration
//! alone (streams of [`crate::rng`] indexed by the iteration) and the saved state is the whole
//! state (weights, optimizer moments and steps, any running statistics or baselines).

use std::time::Instant;

/// The first bytes of a saved training state (and its format version).
pub const STATE_MAGIC: &[u8; 16] = b"pipeline-train-2";

/// What the host of a training run (the engine's stage context) offers it.
pub trait Host {
    type Error;
    /// The state an interrupted run of the same stage saved, if any.
    fn resume_state(&self) -> Option<Vec<u8>>;
    /// Whether a save is due now; `last_save` is the run's start or its last save.
    fn save_due(&self, last_save: Instant) -> bool;
    /// Replaces the saved state.
    fn save_state(&self, state: &[u8]) -> Result<(), Self::Error>;
    /// The number of iterations of the run.
    fn set_total(&self, total: u64);
    /// `delta` more iterations done.
    fn advance(&self, delta: u64);
    /// A progress text (an iteration's losses, or why the run does not resume).
    fn message(&self, text: &str);
}

/// A model in training, as the driver sees it. `E` is the host's error type.
pub trait Training<E> {
    /// One row of the training log.
    type Row;
    /// A decoded saved state.
    type State;
    /// Iterations done, counted from the start of training (a resumed checkpoint continues).
    fn iteration(&self) -> u64;
    /// One iteration.
    fn step(&mut self) -> Result<Self::Row, E>;
    /// The progress message of a row (it must start with `it `).
    fn describe(&self, row: &Self::Row) -> String;
    /// Everything the model needs to continue exactly.
    fn save(&self) -> Result<Vec<u8>, E>;
    /// The state in `bytes` of [`Training::save`], or why they are not one.
    fn decode(&self, bytes: &[u8]) -> Result<Self::State, String>;
    /// The iteration a decoded state is at.
    fn state_iteration(state: &Self::State) -> u64;
    /// Replaces the model's state by `state`; on an error the model is unchanged.
    fn restore(&mut self, state: Self::State) -> Result<(), String>;
    /// The log rows as bytes.
    fn encode_log(&self, rows: &[Self::Row]) -> Result<Vec<u8>, E>;
    /// The rows of [`Training::encode_log`], or why the bytes are not this run's log.
    fn decode_log(&self, bytes: &[u8]) -> Result<Vec<Self::Row>, String>;
}

/// Runs `model` until `iterations` iterations of this run are done and returns their rows
/// (including those of an interrupted earlier run it resumed from).
pub fn drive<H, T>(model: &mut T, iterations: u64, host: &H) -> Result<Vec<T::Row>, H::Error>
where
    H: Host,
    T: Training<H::Error>,
{
    host.set_total(iterations);
    let first = model.iteration();
    let mut rows = Vec::new();
    if let Some(state) = host.resume_state() {
        match resume(model, &state, first, iterations) {
            Ok(saved) => {
                rows = saved;
                let done = rows.len();
                host.message(&format!(
                    "resuming an interrupted run after {done} of {iterations} iterations"
                ));
                host.advance(done as u64);
            }
            Err(why) => host.message(&format!(
                "not resuming from the saved state ({why}); starting from the beginning"
            )),
        }
    }
    let mut last_save = Instant::now();
    while (rows.len() as u64) < iterations {
        let row = model.step()?;
        host.message(&model.describe(&row));
        host.advance(1);
        rows.push(row);
        if (rows.len() as u64) < iterations && host.save_due(last_save) {
            let state = encode_state(&model.save()?, &model.encode_log(&rows)?);
            host.save_state(&state)?;
            last_save = Instant::now();
        }
    }
    Ok(rows)
}

/// Restores `model` from a saved state of a run that started at iteration `first` and does
/// `iterations`; returns the rows it had logged.
fn resume<E, T: Training<E>>(
    model: &mut T,
    state: &[u8],
    first: u64,
    iterations: u64,
) -> Result<Vec<T::Row>, String> {
    let (saved, log) = decode_state(state).ok_or("it is damaged or of another version")?;
    let saved = model.decode(saved)?;
    let rows = model.decode_log(log)?;
    let n = rows.len() as u64;
    let at = T::state_iteration(&saved);
    if at.checked_sub(first).filter(|&d| d == n && d <= iterations).is_none() {
        return Err(format!(
            "it is at iteration {at} with {n} log rows, this run goes from {first} to {}",
            first + iterations
        ));
    }
    model.restore(saved)?;
    Ok(rows)
}

/// A saved training state: the magic, the model state's length and bytes, then the log.
pub fn encode_state(model: &[u8], log: &[u8]) -> Vec<u8> {
    [STATE_MAGIC.as_slice(), &(model.len() as u64).to_le_bytes(), model, log].concat()
}

/// The model state and log bytes of [`encode_state`]; `None` for anything else.
pub fn decode_state(bytes: &[u8]) -> Option<(&[u8], &[u8])> {
    let (len, rest) = bytes.strip_prefix(STATE_MAGIC.as_slice())?.split_first_chunk::<8>()?;
    rest.split_at_checked(usize::try_from(u64::from_le_bytes(*len)).ok()?)
}

#[cfg(test)]
mod tests {
    use std::cell::RefCell;

    use super::*;

    /// A "model" whose state is a running hash of its iterations: any lost or repeated
    /// iteration shows in the final value.
    struct Counter {
        iteration: u64,
        value: u64,
        fail_at: Option<u64>,
    }

    fn mix(v: u64, i: u64) -> u64 {
        (v ^ i).wrapping_mul(0x9E37_79B9_7F4A_7C15).rotate_left(17)
    }

    impl Training<String> for Counter {
        type Row = (u64, u64);
        type State = (u64, u64);
        fn iteration(&self) -> u64 {
            self.iteration
        }
        fn step(&mut self) -> Result<(u64, u64), String> {
            if self.fail_at == Some(self.iteration) {
                return Err(format!("failed at {}", self.iteration));
            }
            self.value = mix(self.value, self.iteration);
            self.iteration += 1;
            Ok((self.iteration, self.value))
        }
        fn describe(&self, row: &(u64, u64)) -> String {
            format!("it {}", row.0)
        }
        fn save(&self) -> Result<Vec<u8>, String> {
            Ok([self.iteration.to_le_bytes(), self.value.to_le_bytes()].concat())
        }
        fn decode(&self, bytes: &[u8]) -> Result<(u64, u64), String> {
            let b: [u8; 16] = bytes.try_into().map_err(|_| "not 16 bytes".to_string())?;
            let (i, v) = b.split_at(8);
            Ok((
                u64::from_le_bytes(i.try_into().unwrap()),
                u64::from_le_bytes(v.try_into().unwrap()),
            ))
        }
        fn state_iteration(state: &(u64, u64)) -> u64 {
            state.0
        }
        fn restore(&mut self, state: (u64, u64)) -> Result<(), String> {
            (self.iteration, self.value) = state;
            Ok(())
        }
        fn encode_log(&self, rows: &[(u64, u64)]) -> Result<Vec<u8>, String> {
            Ok(rows
                .iter()
                .flat_map(|(a, b)| [a.to_le_bytes(), b.to_le_bytes()])
                .flatten()
                .collect())
        }
        fn decode_log(&self, bytes: &[u8]) -> Result<Vec<(u64, u64)>, String> {
            if !bytes.len().is_multiple_of(16) {
                return Err("its log is ragged".into());
            }
            Ok(bytes.chunks(16).map(|c| self.decode(c).unwrap()).collect())
        }
    }

    #[derive(Default)]
    struct Recorder {
        offer: Option<Vec<u8>>,
        saved: RefCell<Vec<Vec<u8>>>,
        notes: RefCell<Vec<String>>,
        advanced: RefCell<u64>,
    }

    impl Host for Recorder {
        type Error = String;
        fn resume_state(&self) -> Option<Vec<u8>> {
            self.offer.clone()
        }
        fn save_due(&self, _: Instant) -> bool {
            true
        }
        fn save_state(&self, state: &[u8]) -> Result<(), String> {
            self.saved.borrow_mut().push(state.to_vec());
            Ok(())
        }
        fn set_total(&self, _: u64) {}
        fn advance(&self, delta: u64) {
            *self.advanced.borrow_mut() += delta;
        }
        fn message(&self, text: &str) {
            if !text.starts_with("it ") {
                self.notes.borrow_mut().push(text.to_string());
            }
        }
    }

    fn counter(at: u64) -> Counter {
        Counter { iteration: at, value: 1, fail_at: None }
    }

    #[test]
    fn resuming_from_any_save_gives_the_uninterrupted_rows() {
        let host = Recorder::default();
        let straight = drive(&mut counter(10), 5, &host).unwrap();
        assert_eq!(straight.iter().map(|r| r.0).collect::<Vec<_>>(), [11, 12, 13, 14, 15]);
        let saved = host.saved.borrow().clone();
        assert_eq!(saved.len(), 4, "a save after every iteration but the last");
        for (k, state) in saved.into_iter().enumerate() {
            let host = Recorder { offer: Some(state), ..Recorder::default() };
            let mut model = counter(10);
            assert_eq!(drive(&mut model, 5, &host).unwrap(), straight, "after {}", k + 1);
            assert_eq!(model.value, straight[4].1);
            assert_eq!(*host.advanced.borrow(), 5);
            let notes = host.notes.borrow().clone();
            assert_eq!(
                notes,
                [format!("resuming an interrupted run after {} of 5 iterations", k + 1)]
            );
        }
    }

    #[test]
    fn a_state_that_does_not_fit_is_ignored_with_the_reason() {
        let host = Recorder::default();
        let straight = drive(&mut counter(0), 2, &host).unwrap();
        let longer = Recorder::default();
        drive(&mut counter(0), 4, &longer).unwrap();
        let past_the_end = longer.saved.borrow()[2].clone();
        let mut truncated = longer.saved.borrow()[0].clone();
        truncated.pop();
        let other_start = host.saved.borrow()[0].clone();
        for (state, why, first) in [
            (past_the_end, "it is at iteration 3 with 3 log rows, this run goes from 0 to 2", 0),
            (truncated, "its log is ragged", 0),
            (b"junk".to_vec(), "it is damaged or of another version", 0),
            (other_start, "it is at iteration 1 with 1 log rows, this run goes from 5 to 7", 5),
        ] {
            let host = Recorder { offer: Some(state), ..Recorder::default() };
            let rows = drive(&mut counter(first), 2, &host).unwrap();
            if first == 0 {
                assert_eq!(rows, straight);
            }
            assert_eq!(
                host.notes.borrow().clone(),
                [format!("not resuming from the saved state ({why}); starting from the beginning")]
            );
        }
    }

    #[test]
    fn a_failing_step_stops_the_run_with_its_error() {
        let host = Recorder::default();
        let mut model = Counter { fail_at: Some(2), ..counter(0) };
        assert_eq!(drive(&mut model, 5, &host).unwrap_err(), "failed at 2");
        assert_eq!(host.saved.borrow().len(), 2);
    }
}
