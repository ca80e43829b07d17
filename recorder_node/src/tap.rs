//! The recorder's tap: what the recorder reads, handed to another node of
//! the same process (the live view `/foxglove` when `ftc launch` hosts it
//! beside the recorder), so that node needs no DDS reader of its own. One
//! sink per thread (the nodes of a process share one current-thread
//! runtime); nothing installed: [`offer`] does nothing.

use std::cell::RefCell;
use std::rc::Rc;

/// Receives (topic, encapsulation header + CDR body, publish time ns or 0).
pub type Sink = Rc<dyn Fn(&str, &[u8], u64)>;

thread_local! {
    static SINK: RefCell<Option<Sink>> = const { RefCell::new(None) };
}

/// Installs `sink` (replacing any) on this thread.
pub fn install(sink: Sink) {
    SINK.with(|s| *s.borrow_mut() = Some(sink));
}

/// Removes this thread's sink.
pub fn clear() {
    SINK.with(|s| *s.borrow_mut() = None);
}

/// Whether a sink is installed on this thread.
pub fn installed() -> bool {
    SINK.with(|s| s.borrow().is_some())
}

/// Hands a message read by the recorder to the sink, if there is one.
pub fn offer(topic: &str, bytes: &[u8], publish_ns: u64) {
    let sink = SINK.with(|s| s.borrow().clone());
    if let Some(f) = sink {
        f(topic, bytes, publish_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    #[test]
    fn offers_reach_the_installed_sink_only() {
        offer("/a", b"x", 1); // nothing installed: nothing happens
        let seen = Rc::new(Cell::new(0u64));
        let s = seen.clone();
        install(Rc::new(move |t, b, ts| {
            assert_eq!((t, b), ("/a", &b"xy"[..]));
            s.set(s.get() + ts);
        }));
        assert!(installed());
        offer("/a", b"xy", 5);
        offer("/a", b"xy", 2);
        assert_eq!(seen.get(), 7);
        clear();
        offer("/a", b"xy", 100);
        assert_eq!(seen.get(), 7);
        assert!(!installed());
    }
}
