//! `s2s-rtde`: the Universal Robots Real-Time Data Exchange protocol (v2).
//!
//! WIP (issue 3): codec, variable table, client, servo contract; the server
//! building blocks follow.
#![warn(missing_docs)]

pub mod client;
pub mod codec;
mod plan;
pub mod recipe;
pub mod seqlock;
pub mod server;
pub mod servo_contract;
pub mod types;
pub mod vars;

pub use codec::{ControllerVersion, PackageType};
pub use recipe::{InputRecipe, OutputRecipe};
pub use types::{DataType, Value};
pub use vars::{InputState, InputVar, OutputVar, RobotState};
