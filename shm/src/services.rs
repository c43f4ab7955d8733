//! Service names under a namespace, and helpers that open every service with
//! the QoS that both sides must agree on.
//!
//! | service | pattern | payload | publishers | subscribers | history | buffer |
//! |---|---|---|---|---|---|---|
//! | `<ns>/observation` | pub-sub | [`Observation`] | 1 (controller; doubles as single-instance guard) | 8 | 1 | ≤ 4 |
//! | `<ns>/observation` | event | — | 2 | 8 | | |
//! | `<ns>/action` | pub-sub | [`Action`] | 4 (learner; slack for a dead one not yet cleaned) | 4 | 0 | ≤ 8 |
//! | `<ns>/action` | event | — | 8 | 2 | | |
//! | `<ns>/step` | pub-sub | [`StepRecord`] | 1 | 8 | 0 | ≤ 256 |
//! | `<ns>/status` | pub-sub | [`ControllerStatus`] | 1 | 8 | 1 | ≤ 1 |
//! | `<ns>/command` | pub-sub | [`Command`] | 8 | 2 | 0 | ≤ 16 |
//! | `<ns>/command_result` | pub-sub | [`CommandResult`] | 1 | 8 | 16 | ≤ 16 |
//! | `<ns>/camera/<name>` | pub-sub | `[u8]` + [`FrameHeader`] user header | 1 (the camera's producer) | 8 | 2 | ≤ 2 |
//!
//! Every service allows at most 16 nodes (`max_nodes`): the controller, its
//! command-intake thread's node, learners, `ctl`, monitors, tests.
//! All pub-sub services enable safe overflow (a slow subscriber loses its
//! oldest sample, the publisher never blocks). Dead-node cleanup stays at
//! iceoryx2's default (on). The event services pair with the pub-sub services
//! of the same name, because a subscriber cannot be attached to a WaitSet:
//! the controller notifies `<ns>/observation` after publishing, the learner
//! notifies `<ns>/action` after sending.
//!
//! Always pass an explicit [`Config`] (see [`config`]): `Config::global_config()`
//! silently reads `./config/iceoryx2.toml`.

use iceoryx2::config::Config;
use iceoryx2::node::Node;
use iceoryx2::prelude::{SemanticString, ServiceName};
use iceoryx2::service::Service;
use iceoryx2::service::port_factory::{event, publish_subscribe};

use crate::frame::FrameHeader;
use crate::msg::{Action, Command, CommandResult, ControllerStatus, Observation, StepRecord};

/// The topics, one per service name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    /// `<ns>/observation`
    Observation,
    /// `<ns>/action`
    Action,
    /// `<ns>/step`
    Step,
    /// `<ns>/status`
    Status,
    /// `<ns>/command`
    Command,
    /// `<ns>/command_result`
    CommandResult,
}

impl Topic {
    /// The last path element of the service name.
    pub const fn suffix(self) -> &'static str {
        match self {
            Topic::Observation => "observation",
            Topic::Action => "action",
            Topic::Step => "step",
            Topic::Status => "status",
            Topic::Command => "command",
            Topic::CommandResult => "command_result",
        }
    }
}

/// Largest subscriber buffer for observations.
pub const OBSERVATION_MAX_BUFFER: usize = 4;
/// Largest subscriber buffer for actions.
pub const ACTION_MAX_BUFFER: usize = 8;
/// Largest subscriber buffer for step records.
pub const STEP_MAX_BUFFER: usize = 256;
/// Largest subscriber buffer for commands.
pub const COMMAND_MAX_BUFFER: usize = 16;
/// History and largest subscriber buffer of command results: a sender that
/// subscribes just after sending still gets its answer.
pub const COMMAND_RESULT_HISTORY: usize = 16;
/// Namespace used when none is configured.
pub const DEFAULT_NAMESPACE: &str = "s2s";

/// Opening a service failed.
#[derive(Debug, thiserror::Error)]
pub enum ServiceOpenError {
    /// The namespace does not form a valid service name.
    #[error("invalid service name {name:?} (namespace must be non-empty ASCII without spaces)")]
    InvalidName {
        /// The rejected name.
        name: String,
    },
    /// iceoryx2 refused to open or create the service (for a mismatched
    /// build: `IncompatibleTypes`).
    #[error("open_or_create {name}: {reason}")]
    Open {
        /// The service name.
        name: String,
        /// iceoryx2's error, as text.
        reason: String,
    },
}

/// Checks a namespace: non-empty, ASCII letters, digits, `-`, `_`, `.`, `/`.
pub fn validate_namespace(ns: &str) -> Result<(), String> {
    if ns.is_empty() {
        return Err("must not be empty".into());
    }
    if ns.starts_with('/') || ns.ends_with('/') {
        return Err("must not start or end with '/'".into());
    }
    if let Some(c) = ns
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '/')))
    {
        return Err(format!(
            "contains {c:?}; use ASCII letters, digits, - _ . /"
        ));
    }
    if ns.len() > 200 {
        return Err("longer than 200 characters".into());
    }
    Ok(())
}

/// The full service name of `topic` in namespace `ns`: `<ns>/<topic>`.
pub fn service_name_str(ns: &str, topic: Topic) -> String {
    format!("{ns}/{}", topic.suffix())
}

/// The iceoryx2 [`ServiceName`] of `topic` in namespace `ns`.
pub fn service_name(ns: &str, topic: Topic) -> Result<ServiceName, ServiceOpenError> {
    let name = service_name_str(ns, topic);
    validate_namespace(ns).map_err(|_| ServiceOpenError::InvalidName { name: name.clone() })?;
    ServiceName::new(&name).map_err(|_| ServiceOpenError::InvalidName { name })
}

/// An explicit iceoryx2 config: the defaults, optionally under a private root
/// folder (tests use one per test; production uses `None`). Never reads
/// `./config/iceoryx2.toml`.
pub fn config(root: Option<&std::path::Path>) -> Config {
    let mut c = Config::default();
    if let Some(root) = root {
        let s = root.to_string_lossy();
        let s = if s.ends_with('/') {
            s.into_owned()
        } else {
            format!("{s}/")
        };
        if let Ok(p) = iceoryx2::prelude::Path::new(s.as_bytes()) {
            c.global.set_root_path(&p);
        }
    }
    c
}

fn open_err<E: core::fmt::Debug>(name: &ServiceName) -> impl FnOnce(E) -> ServiceOpenError + '_ {
    move |e| ServiceOpenError::Open {
        name: name.as_str().to_string(),
        reason: format!("{e:?}"),
    }
}

/// Pub-sub port factory of `Payload`.
pub type PubSub<S, Payload> = publish_subscribe::PortFactory<S, Payload, ()>;

/// `<ns>/observation` (pub-sub).
pub fn observation<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<PubSub<S, Observation>, ServiceOpenError> {
    let name = service_name(ns, Topic::Observation)?;
    node.service_builder(&name)
        .publish_subscribe::<Observation>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(OBSERVATION_MAX_BUFFER)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/action` (pub-sub).
pub fn action<S: Service>(node: &Node<S>, ns: &str) -> Result<PubSub<S, Action>, ServiceOpenError> {
    let name = service_name(ns, Topic::Action)?;
    node.service_builder(&name)
        .publish_subscribe::<Action>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(ACTION_MAX_BUFFER)
        .max_publishers(4)
        .max_subscribers(4)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/step` (pub-sub).
pub fn step<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<PubSub<S, StepRecord>, ServiceOpenError> {
    let name = service_name(ns, Topic::Step)?;
    node.service_builder(&name)
        .publish_subscribe::<StepRecord>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(STEP_MAX_BUFFER)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/status` (pub-sub, history 1).
pub fn status<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<PubSub<S, ControllerStatus>, ServiceOpenError> {
    let name = service_name(ns, Topic::Status)?;
    node.service_builder(&name)
        .publish_subscribe::<ControllerStatus>()
        .enable_safe_overflow(true)
        .history_size(1)
        .subscriber_max_buffer_size(1)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/command` (pub-sub).
pub fn command<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<PubSub<S, Command>, ServiceOpenError> {
    let name = service_name(ns, Topic::Command)?;
    node.service_builder(&name)
        .publish_subscribe::<Command>()
        .enable_safe_overflow(true)
        .history_size(0)
        .subscriber_max_buffer_size(COMMAND_MAX_BUFFER)
        .max_publishers(8)
        .max_subscribers(2)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/command_result` (pub-sub, history 16): the controller's answer to
/// every command.
pub fn command_result<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<PubSub<S, CommandResult>, ServiceOpenError> {
    let name = service_name(ns, Topic::CommandResult)?;
    node.service_builder(&name)
        .publish_subscribe::<CommandResult>()
        .enable_safe_overflow(true)
        .history_size(COMMAND_RESULT_HISTORY)
        .subscriber_max_buffer_size(COMMAND_RESULT_HISTORY)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// History and largest subscriber buffer of a camera service: a reader
/// that joins late gets the newest frame, one that falls behind loses the
/// oldest.
pub const CAMERA_MAX_BUFFER: usize = 2;

/// `<ns>/camera/<camera>`: the service name of one camera's frames.
pub fn camera_service_name(ns: &str, camera: &str) -> Result<ServiceName, ServiceOpenError> {
    let name = format!("{ns}/camera/{camera}");
    validate_namespace(ns).map_err(|_| ServiceOpenError::InvalidName { name: name.clone() })?;
    crate::frame::validate_camera_name(camera)
        .map_err(|_| ServiceOpenError::InvalidName { name: name.clone() })?;
    ServiceName::new(&name).map_err(|_| ServiceOpenError::InvalidName { name })
}

/// Pub-sub port factory of one camera: pixels as `[u8]`, [`FrameHeader`]
/// as the user header.
pub type Frames<S> = publish_subscribe::PortFactory<S, [u8], FrameHeader>;

/// `<ns>/camera/<camera>` (pub-sub): one producer, up to 8 readers.
pub fn camera<S: Service>(
    node: &Node<S>,
    ns: &str,
    camera: &str,
) -> Result<Frames<S>, ServiceOpenError> {
    let name = camera_service_name(ns, camera)?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .enable_safe_overflow(true)
        .history_size(CAMERA_MAX_BUFFER)
        .subscriber_max_buffer_size(CAMERA_MAX_BUFFER)
        .max_publishers(1)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/observation` (event): the controller notifies after each observation.
pub fn observation_event<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<event::PortFactory<S>, ServiceOpenError> {
    let name = service_name(ns, Topic::Observation)?;
    node.service_builder(&name)
        .event()
        .max_notifiers(2)
        .max_listeners(8)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

/// `<ns>/action` (event): the learner notifies after each action.
pub fn action_event<S: Service>(
    node: &Node<S>,
    ns: &str,
) -> Result<event::PortFactory<S>, ServiceOpenError> {
    let name = service_name(ns, Topic::Action)?;
    node.service_builder(&name)
        .event()
        .max_notifiers(8)
        .max_listeners(2)
        .max_nodes(16)
        .open_or_create()
        .map_err(open_err(&name))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_live_under_the_namespace() {
        assert_eq!(service_name_str("rig1", Topic::Action), "rig1/action");
        assert_eq!(
            camera_service_name("rig1", "wrist").unwrap().as_str(),
            "rig1/camera/wrist"
        );
        assert!(camera_service_name("rig1", "Wrist").is_err());
        assert!(camera_service_name("rig1", "a/b").is_err());
        assert!(service_name("rig 1", Topic::Action).is_err());
        assert!(service_name("", Topic::Action).is_err());
        assert!(service_name("a/b-c_d.e", Topic::Status).is_ok());
    }
}
