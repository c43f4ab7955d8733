//! `s2s-shm`: the messages the controller and the learner exchange over
//! iceoryx2 shared memory, and the services that carry them.
//!
//! (Being built under issue 5: Observation, Action, StepRecord,
//! ControllerStatus, Command, with a pinned byte layout.)
#![warn(missing_docs)]
