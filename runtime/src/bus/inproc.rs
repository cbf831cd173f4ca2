//! Single-threaded in-process backend with the same shape as [`super::ipc`],
//! for lockstep simulation and unit tests.
//!
//! Semantics follow the IPC defaults: each subscriber has a ring buffer of
//! `capacity` messages (oldest overwritten when full); a subscriber only sees
//! messages published after it was created.

use std::any::Any;
use std::cell::RefCell;
use std::collections::{HashMap, VecDeque};
use std::rc::Rc;

use super::{BusError, Message, Publish, Subscribe};

/// Default per-subscriber buffer, as [`super::ipc::IpcQos::default`].
pub const DEFAULT_CAPACITY: usize = 4;

type Queue<T> = Rc<RefCell<VecDeque<T>>>;

#[derive(Debug)]
struct Topic<T> {
    subscribers: Vec<Queue<T>>,
    capacity: usize,
}

/// A registry of in-process streams by name. Not `Send`: one per thread.
#[derive(Debug, Default)]
pub struct InprocBus {
    topics: RefCell<HashMap<String, Rc<dyn Any>>>,
}

impl InprocBus {
    /// An empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    fn topic<T: Message>(&self, name: &str) -> Result<Rc<RefCell<Topic<T>>>, BusError> {
        let mut topics = self.topics.borrow_mut();
        let entry = topics.entry(name.to_owned()).or_insert_with(|| {
            Rc::new(RefCell::new(Topic::<T> {
                subscribers: Vec::new(),
                capacity: DEFAULT_CAPACITY,
            }))
        });
        Rc::clone(entry)
            .downcast::<RefCell<Topic<T>>>()
            .map_err(|_| BusError::TypeMismatch {
                service: name.to_owned(),
            })
    }

    /// A publisher on `name`.
    pub fn publisher<T: Message>(&self, name: &str) -> Result<InprocPublisher<T>, BusError> {
        Ok(InprocPublisher {
            topic: self.topic(name)?,
        })
    }

    /// A subscriber on `name` (buffer allocated now).
    pub fn subscriber<T: Message>(&self, name: &str) -> Result<InprocSubscriber<T>, BusError> {
        let topic = self.topic::<T>(name)?;
        let queue = Rc::new(RefCell::new(VecDeque::with_capacity(
            topic.borrow().capacity,
        )));
        topic.borrow_mut().subscribers.push(Rc::clone(&queue));
        Ok(InprocSubscriber { queue })
    }
}

/// Sending side of an in-process stream.
#[derive(Debug)]
pub struct InprocPublisher<T> {
    topic: Rc<RefCell<Topic<T>>>,
}

impl<T: Message> Publish<T> for InprocPublisher<T> {
    fn publish(&mut self, value: &T) -> Result<(), BusError> {
        let topic = self.topic.borrow();
        for q in &topic.subscribers {
            let mut q = q.borrow_mut();
            if q.len() == topic.capacity {
                q.pop_front();
            }
            q.push_back(*value);
        }
        Ok(())
    }

    fn publish_with<F: FnOnce(&mut T)>(&mut self, fill: F) -> Result<(), BusError>
    where
        T: Default,
    {
        let mut value = T::default();
        fill(&mut value);
        self.publish(&value)
    }
}

/// Receiving side of an in-process stream.
#[derive(Debug)]
pub struct InprocSubscriber<T> {
    queue: Queue<T>,
}

impl<T: Message> Subscribe<T> for InprocSubscriber<T> {
    fn try_recv(&mut self) -> Result<Option<T>, BusError> {
        Ok(self.queue.borrow_mut().pop_front())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::SimClock;

    #[derive(Debug, Clone, Copy, Default, PartialEq)]
    struct M {
        tick: u64,
    }

    #[test]
    fn fan_out_fifo_and_overwrite() -> Result<(), BusError> {
        let bus = InprocBus::new();
        let mut p = bus.publisher::<M>("a/0/state")?;
        let mut s1 = bus.subscriber::<M>("a/0/state")?;
        let mut s2 = bus.subscriber::<M>("a/0/state")?;
        for tick in 0..6 {
            p.publish_with(|m| m.tick = tick)?;
        }
        assert_eq!(
            s1.try_recv()?,
            Some(M { tick: 2 }),
            "oldest two overwritten"
        );
        assert_eq!(s1.take_newest()?, Some(M { tick: 5 }));
        assert_eq!(s1.try_recv()?, None);
        let clock = SimClock::new(0);
        assert_eq!(
            s2.wait_for(|m| m.tick == 4, 1_000, &clock)?,
            Some(M { tick: 4 })
        );
        assert_eq!(s2.try_recv()?, Some(M { tick: 5 }), "later messages stay");
        assert_eq!(
            s2.wait_for(|m| m.tick == 9, 1_000, &clock)?,
            None,
            "sim polls once"
        );
        assert!(matches!(
            bus.subscriber::<u32>("a/0/state"),
            Err(BusError::TypeMismatch { .. })
        ));
        Ok(())
    }
}
