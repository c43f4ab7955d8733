//! `s2s-rtde`: the Universal Robots Real-Time Data Exchange protocol (v2).
//!
//! (Being built under issue 3: codec, client, server building blocks and the
//! servo contract shared by the controller and the simulator.)
#![warn(missing_docs)]
