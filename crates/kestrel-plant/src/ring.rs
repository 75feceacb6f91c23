//! Fixed-capacity FIFO used for sensor latency queues (allocates only in `new`).

/// A FIFO of at most `capacity` items; pushing into a full queue overwrites the oldest item.
#[derive(Debug, Clone)]
pub(crate) struct Ring<T: Copy> {
    slots: Box<[Option<T>]>,
    head: usize,
    len: usize,
}

impl<T: Copy> Ring<T> {
    /// Queue of `capacity.max(1)` slots.
    pub(crate) fn new(capacity: usize) -> Self {
        Self {
            slots: vec![None; capacity.max(1)].into_boxed_slice(),
            head: 0,
            len: 0,
        }
    }

    pub(crate) fn capacity(&self) -> usize {
        self.slots.len()
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> usize {
        self.len
    }

    /// Appends `item`; returns `true` when the oldest item had to be overwritten.
    pub(crate) fn push(&mut self, item: T) -> bool {
        let cap = self.slots.len();
        let tail = (self.head + self.len) % cap;
        self.slots[tail] = Some(item);
        if self.len == cap {
            self.head = (self.head + 1) % cap;
            true
        } else {
            self.len += 1;
            false
        }
    }

    /// Oldest item, if any.
    pub(crate) fn front(&self) -> Option<&T> {
        if self.len == 0 {
            None
        } else {
            self.slots[self.head].as_ref()
        }
    }

    /// Removes and returns the oldest item.
    pub(crate) fn pop(&mut self) -> Option<T> {
        if self.len == 0 {
            return None;
        }
        let item = self.slots[self.head].take();
        self.head = (self.head + 1) % self.slots.len();
        self.len -= 1;
        item
    }
}

/// A latency queue entry: the reading and the tick at which it becomes visible.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Pending<T: Copy> {
    pub(crate) publish_tick: u64,
    pub(crate) reading: T,
}

/// Pops every entry visible at `tick` and returns the newest of them (older visible entries
/// are stale and dropped; with one call per tick there is never more than one).
pub(crate) fn pop_visible<T: Copy>(queue: &mut Ring<Pending<T>>, tick: u64) -> Option<T> {
    let mut out = None;
    while queue.front().is_some_and(|p| p.publish_tick <= tick) {
        out = queue.pop().map(|p| p.reading);
    }
    out
}

/// Queue capacity for a sensor of period `period_ticks` and latency `latency_ticks`: the
/// number of readings in flight when called every tick, plus one.
pub(crate) fn capacity_for(period_ticks: u64, latency_ticks: u64) -> usize {
    let in_flight = latency_ticks / period_ticks.max(1) + 1;
    usize::try_from(in_flight + 1).unwrap_or(usize::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fifo_order_and_overwrite() {
        let mut r = Ring::new(3);
        assert_eq!(r.capacity(), 3);
        assert_eq!(r.pop(), None::<u32>);
        for i in 0..3 {
            assert!(!r.push(i));
        }
        assert!(r.push(3));
        assert_eq!(r.len(), 3);
        assert_eq!(r.pop(), Some(1));
        assert_eq!(r.pop(), Some(2));
        r.push(4);
        assert_eq!(r.pop(), Some(3));
        assert_eq!(r.pop(), Some(4));
        assert_eq!(r.pop(), None);
    }

    #[test]
    fn pop_visible_returns_newest_due() {
        let mut q = Ring::new(4);
        for t in [2u64, 4, 6] {
            q.push(Pending {
                publish_tick: t,
                reading: t * 10,
            });
        }
        assert_eq!(pop_visible(&mut q, 1), None);
        assert_eq!(pop_visible(&mut q, 5), Some(40));
        assert_eq!(q.len(), 1);
        assert_eq!(pop_visible(&mut q, 6), Some(60));
    }
}
