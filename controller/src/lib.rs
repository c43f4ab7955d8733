//! `s2s-controller`: the hard 7.5 Hz loop between the UR3e and the learner.
//!
//! (Being built under issue 5.)
#![warn(missing_docs)]
