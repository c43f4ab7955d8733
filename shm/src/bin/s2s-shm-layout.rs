//! `s2s-shm-layout`: prints the layout of every message as the Rust
//! definitions have it, as JSON, for other languages' drift checks (the
//! Python package's `s2s_bus.layout check`, run by
//! `tests/tests/python_bus.rs`).
//!
//! Each message: name, iceoryx2 type name, size, alignment, and every
//! field's name, type (`core::any::type_name`), offset (`offset_of!`) and
//! size; every enum's and bit set's values; the services' buffer constants.
//! Nothing here is written by hand twice: a field added to a message and
//! not listed below fails to compile (the destructuring is exhaustive), and
//! so does an enum variant.
//!
//! ```text
//! s2s-shm-layout | ./dev python -m s2s_bus.layout check -
//! ```
use core::mem::{align_of, offset_of, size_of, size_of_val};
use std::fmt::Write;

use iceoryx2::prelude::ZeroCopySend;
use s2s_shm::{
    Action, Command, CommandKind, CommandRefusal, CommandResult, CommandSource, ControllerState,
    ControllerStatus, FaultFlags, FrameHeader, LimitFlags, Observation, PendingRequest,
    PixelFormat, SCHEMA_VERSION, StatusFlags, StepMode, StepRecord, services,
};

struct Field {
    name: &'static str,
    ty: &'static str,
    offset: usize,
    size: usize,
}

fn type_of<T>(_: &T) -> &'static str {
    core::any::type_name::<T>()
}

macro_rules! message {
    ($t:ident { $($f:ident),* $(,)? }) => {{
        // Exhaustive: a field of the struct missing here is a compile error.
        let $t { $($f: _),* } = $t::default();
        let v = $t::default();
        let fields = vec![$(Field {
            name: stringify!($f),
            ty: type_of(&v.$f),
            offset: offset_of!($t, $f),
            size: size_of_val(&v.$f),
        }),*];
        // SAFETY: type_name only returns the #[type_name] string of the derive.
        let type_name = unsafe { <$t as ZeroCopySend>::type_name() };
        (stringify!($t), type_name, size_of::<$t>(), align_of::<$t>(), fields)
    }};
}

fn json_str(s: &str) -> String {
    let mut o = String::from("\"");
    for c in s.chars() {
        match c {
            '"' => o.push_str("\\\""),
            '\\' => o.push_str("\\\\"),
            c => o.push(c),
        }
    }
    o.push('"');
    o
}

fn json_map(items: &[(String, u32)]) -> String {
    let body: Vec<String> = items
        .iter()
        .map(|(k, v)| format!("{}: {v}", json_str(k)))
        .collect();
    format!("{{{}}}", body.join(", "))
}

fn enum_values<E: core::fmt::Debug>(decode: impl Fn(u32) -> Option<E>) -> Vec<(String, u32)> {
    (0..256)
        .filter_map(|v| decode(v).map(|e| (format!("{e:?}"), v)))
        .collect()
}

fn step_modes() -> Vec<(String, u32)> {
    let all = [StepMode::Clamp, StepMode::Reject];
    all.iter()
        .map(|m| {
            // Exhaustive: a new variant is a compile error here.
            match m {
                StepMode::Clamp | StepMode::Reject => {}
            }
            (format!("{m:?}"), *m as u32)
        })
        .collect()
}

fn bits(all: &[(&str, u32)]) -> Vec<(String, u32)> {
    all.iter().map(|(n, v)| (n.to_string(), *v)).collect()
}

fn main() {
    let messages = [
        message!(Observation {
            seq,
            tick,
            robot_time_s,
            mono_ns,
            episode_id,
            episode_step,
            status_flags,
            tcp_pose,
            tcp_speed,
            tcp_force,
            q,
            qd,
            target_xyz,
            gripper_opening,
            reward,
            last_action,
            terminal,
            truncated,
            state,
            _pad,
        }),
        message!(Action {
            obs_seq,
            policy_version,
            delta_xyz,
            gripper
        }),
        message!(StepRecord {
            tick,
            obs_seq,
            action_obs_seq,
            policy_version,
            episode_id,
            episode_step,
            limit_flags,
            proposed,
            executed,
            target_xyz,
            measured_xyz,
            deadline_ns,
            wake_late_ns,
            action_wait_ns,
            cycle_ns,
            skipped_periods,
            state,
            _pad,
        }),
        message!(ControllerStatus {
            mono_ns,
            ticks,
            missed_periods,
            holds,
            faults,
            stale_actions,
            episode_id,
            episode_step,
            max_episode_steps,
            state,
            fault_flags,
            step_mode,
            allow_learner_clear,
            rate_hz,
            action_deadline_s,
            step_max_axis,
            step_max_norm,
            box_min,
            box_max,
            z_min,
            gripper_min,
            gripper_max,
            gripper_step_max,
            tcp_length,
            home_q,
            late_p99_ns,
            late_max_ns,
            commands_accepted,
            commands_refused,
            status_flags,
            pending_request,
            reach_min_radius,
            reach_max,
            watch_margin,
            home_xyz,
            force_limit,
        }),
        message!(Command { seq, kind, source }),
        message!(CommandResult {
            seq,
            tick,
            kind,
            source,
            accepted,
            reason,
            state,
            _pad
        }),
        message!(FrameHeader {
            seq,
            mono_ns,
            robot_time,
            tick,
            width,
            height,
            stride,
            format,
            camera_id,
            _pad,
            camera,
        }),
    ];
    let mut out = String::from("{\n \"messages\": [\n");
    for (i, (name, type_name, size, align, fields)) in messages.iter().enumerate() {
        let fs: Vec<String> = fields
            .iter()
            .map(|f| {
                format!(
                    "   {{\"name\": {}, \"type\": {}, \"offset\": {}, \"size\": {}}}",
                    json_str(f.name),
                    json_str(f.ty),
                    f.offset,
                    f.size
                )
            })
            .collect();
        let _ = write!(
            out,
            "  {{\"name\": {}, \"type_name\": {}, \"size\": {size}, \"align\": {align}, \"fields\": [\n{}\n  ]}}{}\n",
            json_str(name),
            json_str(type_name),
            fs.join(",\n"),
            if i + 1 < messages.len() { "," } else { "" }
        );
    }
    let enums = [
        (
            "ControllerState",
            enum_values(|v| u8::try_from(v).ok().and_then(ControllerState::from_u8)),
        ),
        ("CommandKind", enum_values(CommandKind::from_u32)),
        ("CommandSource", enum_values(CommandSource::from_u32)),
        ("StepMode", step_modes()),
        ("PendingRequest", enum_values(PendingRequest::from_u32)),
        ("CommandRefusal", enum_values(CommandRefusal::from_u32)),
        ("PixelFormat", enum_values(PixelFormat::from_u32)),
    ];
    let flags = [
        (
            "LimitFlags",
            bits(
                &LimitFlags::ALL
                    .iter()
                    .map(|(n, f)| (*n, f.0))
                    .collect::<Vec<_>>(),
            ),
        ),
        (
            "StatusFlags",
            bits(
                &StatusFlags::ALL
                    .iter()
                    .map(|(n, f)| (*n, f.0))
                    .collect::<Vec<_>>(),
            ),
        ),
        (
            "FaultFlags",
            bits(
                &FaultFlags::ALL
                    .iter()
                    .map(|(n, f)| (*n, f.0))
                    .collect::<Vec<_>>(),
            ),
        ),
    ];
    let section = |items: &[(&str, Vec<(String, u32)>)]| -> String {
        let v: Vec<String> = items
            .iter()
            .map(|(n, m)| format!("  {}: {}", json_str(n), json_map(m)))
            .collect();
        v.join(",\n")
    };
    let _ = writeln!(out, " ],\n \"enums\": {{\n{}\n }},", section(&enums));
    let _ = writeln!(out, " \"flags\": {{\n{}\n }},", section(&flags));
    let _ = writeln!(
        out,
        " \"constants\": {{\"SCHEMA_VERSION\": {SCHEMA_VERSION}, \"OBSERVATION_MAX_BUFFER\": {}, \
         \"ACTION_MAX_BUFFER\": {}, \"STEP_MAX_BUFFER\": {}, \"COMMAND_MAX_BUFFER\": {}, \
         \"COMMAND_RESULT_HISTORY\": {}, \"CAMERA_MAX_BUFFER\": {}, \"DEFAULT_NAMESPACE\": {}}}\n}}",
        services::OBSERVATION_MAX_BUFFER,
        services::ACTION_MAX_BUFFER,
        services::STEP_MAX_BUFFER,
        services::COMMAND_MAX_BUFFER,
        services::COMMAND_RESULT_HISTORY,
        services::CAMERA_MAX_BUFFER,
        json_str(services::DEFAULT_NAMESPACE)
    );
    print!("{out}");
}
