//! A bounded window over one recorded stream, for the readers that re-run a recording while they
//! read it (`replay --verify`, `--resimulate`): a sample waits in its window until what goes
//! with it (the output computed from it, the other streams of its step) has been read. The
//! streams of a run reach the file within a fraction of a second of each other, so a window
//! holds a few hundred samples; only a file that lacks a stream fills one, and then its oldest
//! sample is judged without what it waited for. Memory is bounded whatever the run's length.

use cfmmr_runtime::step::guard::Checked;
use std::collections::VecDeque;

/// The most samples a window holds (16 s of a 1 kHz stream).
pub(super) const WINDOW: usize = 1 << 14;

/// Something recorded at a plant step.
pub(super) trait Stepped: Copy {
    /// Its plant step.
    fn at(&self) -> u64;
}

impl<T: Checked + Copy> Stepped for T {
    fn at(&self) -> u64 {
        self.step()
    }
}

/// What a window knows of the sample of a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Lookup<T> {
    /// It was read.
    Found(T),
    /// It is not in the file: the stream has gone past its step (or ended).
    Missing,
    /// Not yet read.
    Pending,
}

/// The samples of one stream not yet used by every reader of them, in the order read.
#[derive(Debug)]
pub(super) struct Window<T> {
    items: VecDeque<T>,
    newest: Option<u64>,
    ended: bool,
}

impl<T> Default for Window<T> {
    fn default() -> Self {
        Self {
            items: VecDeque::new(),
            newest: None,
            ended: false,
        }
    }
}

impl<T: Stepped> Window<T> {
    /// One more sample of the stream; the oldest goes when the window is full.
    pub(super) fn push(&mut self, v: T) {
        self.newest = Some(self.newest.map_or(v.at(), |n| n.max(v.at())));
        if self.items.len() == WINDOW {
            self.items.pop_front();
        }
        self.items.push_back(v);
    }

    /// The file has been read: what is not here now never will be.
    pub(super) fn end(&mut self) {
        self.ended = true;
    }

    /// The sample of `step` (of several, the last read): known once the stream has gone past
    /// the step or ended, or when `now` (it is judged with what has been read).
    pub(super) fn lookup(&self, step: u64, now: bool) -> Lookup<T> {
        let found = self
            .items
            .iter()
            .take_while(|v| v.at() <= step)
            .filter(|v| v.at() == step)
            .last();
        let settled = now || self.ended || self.newest.is_some_and(|n| n > step);
        match (found, settled) {
            (_, false) => Lookup::Pending,
            (Some(v), true) => Lookup::Found(*v),
            (None, true) => Lookup::Missing,
        }
    }

    /// Forgets the samples before `step`: no reader needs them any more.
    pub(super) fn forget_before(&mut self, step: u64) {
        while self.items.front().is_some_and(|v| v.at() < step) {
            self.items.pop_front();
        }
    }

    /// Samples held.
    pub(super) fn len(&self) -> usize {
        self.items.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use cfmmr_runtime::wire::SensorSample;

    fn at(step: u64) -> SensorSample {
        SensorSample {
            step,
            ..SensorSample::default()
        }
    }

    #[test]
    fn a_step_is_pending_until_the_stream_passes_it_or_ends() {
        let mut w = Window::default();
        w.push(at(3));
        // Another sample of step 3 may still come.
        assert_eq!(w.lookup(3, false), Lookup::Pending);
        assert_eq!(w.lookup(3, true), Lookup::Found(at(3)));
        assert_eq!(w.lookup(4, false), Lookup::Pending);
        assert_eq!(w.lookup(2, false), Lookup::Missing);
        w.push(at(5));
        assert_eq!(w.lookup(3, false), Lookup::Found(at(3)));
        assert_eq!(w.lookup(4, false), Lookup::Missing);
        assert_eq!(w.lookup(6, false), Lookup::Pending);
        w.end();
        assert_eq!(w.lookup(6, false), Lookup::Missing);
        w.forget_before(5);
        assert_eq!((w.len(), w.lookup(3, false)), (1, Lookup::Missing));
    }

    #[test]
    fn of_two_samples_of_a_step_the_last_read_is_found() {
        let mut w = Window::default();
        let second = SensorSample {
            stamp_ns: 9,
            ..at(3)
        };
        [at(3), second, at(4)].into_iter().for_each(|v| w.push(v));
        assert_eq!(w.lookup(3, false), Lookup::Found(second));
    }

    #[test]
    fn a_full_window_forgets_its_oldest() {
        let mut w = Window::default();
        (0..WINDOW as u64 + 10).for_each(|k| w.push(at(k)));
        assert_eq!(w.len(), WINDOW);
        assert_eq!(w.lookup(9, false), Lookup::Missing);
        assert_eq!(w.lookup(10, false), Lookup::Found(at(10)));
    }
}
