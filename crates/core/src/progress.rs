//! The one progress interface of clipgrasp's long stages (encoding, both trainings, the CLIP
//! training, evaluation, the demo). A stage reports through `&dyn Progress`; the command line
//! draws bars with it, a server or a ROS node can forward it, tests record it ([`Recorder`]),
//! and [`Silent`] drops it. Every method has an empty default, so an implementation overrides
//! only what it shows.
//!
//! A stage calls [`Progress::begin`] once per task, then [`Progress::set_position`] or
//! [`Progress::advance`] as work is done, [`Progress::status`] for the changing line (rates,
//! loss, ETA), [`Progress::log`] for lines worth keeping, and [`Progress::end`].

use std::sync::Mutex;

/// Receives the progress of a stage. Shared across the threads of a stage (`Sync`).
pub trait Progress: Send + Sync {
    /// A task begins: `total` units of `unit` ("steps", "crops", "views"); 0 when unknown.
    fn begin(&self, _task: &str, _total: u64, _unit: &str) {}
    /// Units of the current task done so far.
    fn set_position(&self, _done: u64) {}
    /// `n` more units of the current task are done.
    fn advance(&self, _n: u64) {}
    /// The current task's changing status (rates, loss, ETA); replaces the previous one.
    fn status(&self, _text: &str) {}
    /// A line worth keeping (a stage header, a summary, a warning).
    fn log(&self, _line: &str) {}
    /// The current task is over.
    fn end(&self) {}
}

/// Reports nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct Silent;

impl Progress for Silent {}

/// One call on a [`Recorder`].
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Begin {
        task: String,
        total: u64,
        unit: String,
    },
    Position(u64),
    Advance(u64),
    Status(String),
    Log(String),
    End,
}

/// Keeps every call, in order (for tests and for callers that forward progress later).
#[derive(Debug, Default)]
pub struct Recorder {
    events: Mutex<Vec<Event>>,
}

impl Recorder {
    pub fn new() -> Self {
        Self::default()
    }

    /// The calls so far.
    pub fn events(&self) -> Vec<Event> {
        self.lock().clone()
    }

    /// The lines of [`Progress::log`] so far.
    pub fn lines(&self) -> Vec<String> {
        self.lock()
            .iter()
            .filter_map(|e| match e {
                Event::Log(l) => Some(l.clone()),
                _ => None,
            })
            .collect()
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Event>> {
        self.events.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn push(&self, e: Event) {
        self.lock().push(e);
    }
}

impl Progress for Recorder {
    fn begin(&self, task: &str, total: u64, unit: &str) {
        self.push(Event::Begin {
            task: task.into(),
            total,
            unit: unit.into(),
        });
    }
    fn set_position(&self, done: u64) {
        self.push(Event::Position(done));
    }
    fn advance(&self, n: u64) {
        self.push(Event::Advance(n));
    }
    fn status(&self, text: &str) {
        self.push(Event::Status(text.into()));
    }
    fn log(&self, line: &str) {
        self.push(Event::Log(line.into()));
    }
    fn end(&self) {
        self.push(Event::End);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recorder_keeps_calls_in_order_across_threads() {
        let r = Recorder::new();
        let p: &dyn Progress = &r;
        p.begin("encode", 4, "crops");
        std::thread::scope(|s| {
            for _ in 0..4 {
                s.spawn(|| p.advance(1));
            }
        });
        p.log("done");
        p.end();
        let ev = r.events();
        assert_eq!(
            ev[0],
            Event::Begin {
                task: "encode".into(),
                total: 4,
                unit: "crops".into()
            }
        );
        assert_eq!(ev.iter().filter(|e| **e == Event::Advance(1)).count(), 4);
        assert_eq!(ev.last(), Some(&Event::End));
        assert_eq!(r.lines(), vec!["done".to_string()]);
        // Silent accepts everything.
        Silent.begin("x", 0, "");
        Silent.end();
    }
}
