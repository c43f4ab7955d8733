//! `s2s-hil-sim`: a MuJoCo UR3e with a Hand-E gripper behind the real UR
//! interfaces.
//!
//! (Being built under issue 4.)
#![warn(missing_docs)]
