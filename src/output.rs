//! Where things are printed: JSON lines on stdout (a closed pipe stops the printing, it does
//! not crash), and progress on stderr: on a terminal with indicatif (a line per stage, a bar for
//! stages that report progress); without one, as a log, one plain line per stage event (start,
//! ran, failed, skipped, corrupt, wrote) and the summary, as cargo and make print to a log;
//! nothing with `-q`.

use std::collections::HashMap;
use std::io::{IsTerminal, Write};
use std::time::Duration;

use engine::{Event, Status};
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// Writes lines to stdout until the reader goes away.
#[derive(Default)]
pub struct Stdout {
    closed: bool,
}

impl Stdout {
    pub fn line(&mut self, text: &str) {
        if self.closed {
            return;
        }
        let mut out = std::io::stdout().lock();
        if writeln!(out, "{text}").and_then(|_| out.flush()).is_err() {
            self.closed = true;
        }
    }

    pub fn json(&mut self, value: &impl serde::Serialize) {
        match serde_json::to_string(value) {
            Ok(text) => self.line(&text),
            Err(e) => eprintln!("error: cannot write json: {e} (this is a bug in pipeline)"),
        }
    }
}

/// How progress reaches stderr.
enum Sink {
    /// `-q`: nothing.
    Quiet,
    /// A terminal: bars and spinners, finished stages printed above them.
    Bars(MultiProgress),
    /// Not a terminal (a log file, CI): one plain line per event.
    Lines,
}

/// Progress on stderr.
pub struct Progress {
    sink: Sink,
    bars: HashMap<String, ProgressBar>,
    cached: usize,
}

impl Progress {
    pub fn new(quiet: bool) -> Self {
        let sink = if quiet {
            Sink::Quiet
        } else if std::io::stderr().is_terminal() {
            Sink::Bars(MultiProgress::with_draw_target(ProgressDrawTarget::stderr()))
        } else {
            Sink::Lines
        };
        Self { sink, bars: HashMap::new(), cached: 0 }
    }

    fn line(&self, text: &str) {
        match &self.sink {
            Sink::Quiet => {}
            Sink::Bars(m) => {
                let _ = m.println(text);
            }
            Sink::Lines => {
                // A closed stderr is not worth failing a run for.
                let mut err = std::io::stderr().lock();
                let _ = writeln!(err, "{text}");
            }
        }
    }

    pub fn event(&mut self, e: &Event) {
        let multi = match &self.sink {
            Sink::Quiet => return,
            Sink::Bars(m) => Some(m),
            Sink::Lines => None,
        };
        match e {
            Event::Start { stage, kind, .. } => {
                let Some(multi) = multi else {
                    self.line(&format!("  start   {stage} ({kind})"));
                    return;
                };
                let bar = multi.add(ProgressBar::new_spinner());
                bar.set_style(
                    ProgressStyle::with_template("{spinner} {prefix:.bold} {msg}")
                        .unwrap_or_else(|_| ProgressStyle::default_spinner()),
                );
                bar.set_prefix(stage.clone());
                bar.set_message(format!("({kind}) running"));
                bar.enable_steady_tick(Duration::from_millis(100));
                self.bars.insert(stage.clone(), bar);
            }
            Event::Progress { stage, done, total } => {
                if let (Some(bar), Some(total)) = (self.bars.get(stage), total) {
                    if bar.length() != Some(*total) {
                        bar.set_style(
                            ProgressStyle::with_template(
                                "{spinner} {prefix:.bold} [{bar:30}] {pos}/{len} {msg} ({eta})",
                            )
                            .unwrap_or_else(|_| ProgressStyle::default_bar())
                            .progress_chars("=> "),
                        );
                        bar.set_length(*total);
                    }
                    bar.set_position(*done);
                }
            }
            Event::Message { stage, text } => {
                if let Some(bar) = self.bars.get(stage) {
                    bar.set_message(text.clone());
                }
            }
            Event::Finish { stage, kind, status, seconds, .. } => match status {
                Status::Cached => self.cached += 1,
                _ => {
                    if let Some(bar) = self.bars.remove(stage) {
                        bar.finish_and_clear();
                    }
                    self.line(&format!("  ran     {stage} ({kind}) in {seconds:.2}s"));
                }
            },
            Event::Failed { stage, kind, error, .. } => {
                if let Some(bar) = self.bars.remove(stage) {
                    bar.finish_and_clear();
                }
                self.line(&format!("  failed  {stage} ({kind}): {error}"));
            }
            Event::Skipped { stage, because, .. } => {
                self.line(&format!("  skipped {stage} ({because})"))
            }
            Event::Corrupt { stage, path, .. } => {
                self.line(&format!("  corrupt object `{path}`: recomputing {stage}"))
            }
            Event::Output { path, .. } => self.line(&format!("  wrote   {path}")),
            Event::OutputFailed { .. } => {}
            Event::Summary { stages, .. } => {
                let ran = stages.iter().filter(|s| s.status == Status::Ran).count();
                self.line(&format!("{ran} ran, {} cached, {} stages", self.cached, stages.len()));
            }
        }
    }
}
