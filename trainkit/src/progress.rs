//! [`Progress`]: where long work reports how far it got. Libraries call it; the program draws
//! it (the `faceretarget` binary as terminal bars), so no library depends on a terminal crate.

use std::sync::Arc;

/// A sink for progress reports, shared by the stages of a long run.
pub trait Progress: Send + Sync + std::fmt::Debug {
    /// Work named `title` starts: `total` units, `done` of them already (a resumed run).
    fn start(&self, title: &str, total: u64, done: u64);
    /// `done` units are complete; `status` says how it goes (a loss, a rate), or is empty.
    fn update(&self, done: u64, status: &str);
    /// The work ended, finished or not.
    fn finish(&self);
}

/// An optional shared [`Progress`]: `None` reports nothing.
pub type ProgressSink = Option<Arc<dyn Progress>>;

/// A report of one piece of work on an optional sink; [`Drop`] finishes it, so an early return
/// leaves no bar behind.
pub struct Reporter<'a>(Option<&'a dyn Progress>);

impl<'a> Reporter<'a> {
    /// Starts `title` on `sink`, if there is one.
    pub fn start(sink: &'a ProgressSink, title: &str, total: u64, done: u64) -> Self {
        let sink = sink.as_deref();
        if let Some(s) = sink {
            s.start(title, total, done);
        }
        Self(sink)
    }

    /// Reports `done` units with `status`.
    pub fn update(&self, done: u64, status: &str) {
        if let Some(s) = self.0 {
            s.update(done, status);
        }
    }
}

impl Drop for Reporter<'_> {
    fn drop(&mut self) {
        if let Some(s) = self.0 {
            s.finish();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[derive(Debug, Default)]
    struct Record(Mutex<Vec<String>>);

    impl Progress for Record {
        fn start(&self, title: &str, total: u64, done: u64) {
            self.0.lock().unwrap().push(format!("start {title} {done}/{total}"));
        }
        fn update(&self, done: u64, status: &str) {
            self.0.lock().unwrap().push(format!("{done} {status}"));
        }
        fn finish(&self) {
            self.0.lock().unwrap().push("finish".into());
        }
    }

    #[test]
    fn a_reporter_starts_updates_and_finishes_when_dropped() {
        let record = Arc::new(Record::default());
        let sink: ProgressSink = Some(record.clone());
        {
            let r = Reporter::start(&sink, "work", 3, 1);
            r.update(2, "ok");
        }
        assert_eq!(*record.0.lock().unwrap(), ["start work 1/3", "2 ok", "finish"]);
        Reporter::start(&None, "nothing", 1, 0).update(1, "");
    }
}
