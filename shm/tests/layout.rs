//! Pins the byte layout of every message (field, offset, size) and checks
//! that `shm/LAYOUT.md` documents exactly these rows, so other languages can
//! rely on the document.
use core::mem::{align_of, offset_of, size_of};
use iceoryx2::prelude::ZeroCopySend;
use s2s_shm::*;

macro_rules! fields {
    ($t:ty; $($f:ident : $ty:literal = $off:literal, $sz:literal;)*) => {{
        let v: Vec<(&str, &str, usize, usize, usize, usize)> = vec![
            $((stringify!($f), $ty, offset_of!($t, $f), $off, {
                let x: $t = Default::default();
                core::mem::size_of_val(&x.$f)
            }, $sz),)*
        ];
        v
    }};
}

fn check(
    name: &str,
    size: usize,
    align: usize,
    exp_size: usize,
    rows: &[(&str, &str, usize, usize, usize, usize)],
) {
    assert_eq!(size, exp_size, "{name} size");
    assert_eq!(align, 8, "{name} align");
    let mut end = 0;
    for (f, _, off, exp_off, sz, exp_sz) in rows {
        assert_eq!(off, exp_off, "{name}.{f} offset");
        assert_eq!(sz, exp_sz, "{name}.{f} size");
        assert_eq!(*off, end, "{name}.{f}: implicit padding before it");
        end = off + sz;
    }
    assert_eq!(end, size, "{name}: implicit tail padding");
    let doc = include_str!("../LAYOUT.md");
    let section = doc
        .split("\n## ")
        .find(|s| s.starts_with(&format!("{name} ")))
        .unwrap_or_else(|| panic!("LAYOUT.md has no section for {name}"));
    assert!(
        section.contains(&format!("size {size} bytes, align {align}")),
        "LAYOUT.md {name}: size/align line"
    );
    let doc_rows: Vec<&str> = section.lines().filter(|l| l.starts_with("| `")).collect();
    assert_eq!(doc_rows.len(), rows.len(), "LAYOUT.md {name}: row count");
    for ((f, ty, off, _, sz, _), line) in rows.iter().zip(doc_rows) {
        let want = format!("| `{f}` | `{ty}` | {off} | {sz} |");
        assert!(
            line.starts_with(&want),
            "LAYOUT.md {name}: want `{want}`, got `{line}`"
        );
    }
}

#[test]
fn observation_layout() {
    let rows = fields!(Observation;
        seq: "u64" = 0, 8;
        tick: "u64" = 8, 8;
        robot_time_s: "f64" = 16, 8;
        mono_ns: "u64" = 24, 8;
        episode_id: "u64" = 32, 8;
        episode_step: "u32" = 40, 4;
        status_flags: "u32" = 44, 4;
        tcp_pose: "[f64; 6]" = 48, 48;
        tcp_speed: "[f64; 6]" = 96, 48;
        tcp_force: "[f64; 6]" = 144, 48;
        q: "[f64; 6]" = 192, 48;
        qd: "[f64; 6]" = 240, 48;
        target_xyz: "[f64; 3]" = 288, 24;
        gripper_opening: "f64" = 312, 8;
        reward: "f64" = 320, 8;
        last_action: "[f64; 4]" = 328, 32;
        terminal: "u8" = 360, 1;
        truncated: "u8" = 361, 1;
        state: "u8" = 362, 1;
        _pad: "[u8; 5]" = 363, 5;
    );
    check(
        "Observation",
        size_of::<Observation>(),
        align_of::<Observation>(),
        368,
        &rows,
    );
}

#[test]
fn action_layout() {
    let rows = fields!(Action;
        obs_seq: "u64" = 0, 8;
        policy_version: "u64" = 8, 8;
        delta_xyz: "[f64; 3]" = 16, 24;
        gripper: "f64" = 40, 8;
    );
    check(
        "Action",
        size_of::<Action>(),
        align_of::<Action>(),
        48,
        &rows,
    );
}

#[test]
fn step_record_layout() {
    let rows = fields!(StepRecord;
        tick: "u64" = 0, 8;
        obs_seq: "u64" = 8, 8;
        action_obs_seq: "u64" = 16, 8;
        policy_version: "u64" = 24, 8;
        episode_id: "u64" = 32, 8;
        episode_step: "u32" = 40, 4;
        limit_flags: "u32" = 44, 4;
        proposed: "[f64; 4]" = 48, 32;
        executed: "[f64; 4]" = 80, 32;
        target_xyz: "[f64; 3]" = 112, 24;
        measured_xyz: "[f64; 3]" = 136, 24;
        deadline_ns: "u64" = 160, 8;
        wake_late_ns: "u64" = 168, 8;
        action_wait_ns: "u64" = 176, 8;
        cycle_ns: "u64" = 184, 8;
        skipped_periods: "u32" = 192, 4;
        state: "u8" = 196, 1;
        _pad: "[u8; 3]" = 197, 3;
    );
    check(
        "StepRecord",
        size_of::<StepRecord>(),
        align_of::<StepRecord>(),
        200,
        &rows,
    );
}

#[test]
fn controller_status_layout() {
    let rows = fields!(ControllerStatus;
        mono_ns: "u64" = 0, 8;
        ticks: "u64" = 8, 8;
        missed_periods: "u64" = 16, 8;
        holds: "u64" = 24, 8;
        faults: "u64" = 32, 8;
        stale_actions: "u64" = 40, 8;
        episode_id: "u64" = 48, 8;
        episode_step: "u32" = 56, 4;
        max_episode_steps: "u32" = 60, 4;
        state: "u32" = 64, 4;
        fault_flags: "u32" = 68, 4;
        step_mode: "u32" = 72, 4;
        allow_learner_clear: "u32" = 76, 4;
        rate_hz: "f64" = 80, 8;
        action_deadline_s: "f64" = 88, 8;
        step_max_axis: "[f64; 3]" = 96, 24;
        step_max_norm: "f64" = 120, 8;
        box_min: "[f64; 3]" = 128, 24;
        box_max: "[f64; 3]" = 152, 24;
        z_min: "f64" = 176, 8;
        gripper_min: "f64" = 184, 8;
        gripper_max: "f64" = 192, 8;
        gripper_step_max: "f64" = 200, 8;
        tcp_length: "f64" = 208, 8;
        home_q: "[f64; 6]" = 216, 48;
        late_p99_ns: "u64" = 264, 8;
        late_max_ns: "u64" = 272, 8;
        commands_accepted: "u64" = 280, 8;
        commands_refused: "u64" = 288, 8;
        status_flags: "u32" = 296, 4;
        pending_request: "u32" = 300, 4;
        reach_min_radius: "f64" = 304, 8;
        reach_max: "f64" = 312, 8;
        watch_margin: "f64" = 320, 8;
        home_xyz: "[f64; 3]" = 328, 24;
        force_limit: "f64" = 352, 8;
    );
    check(
        "ControllerStatus",
        size_of::<ControllerStatus>(),
        align_of::<ControllerStatus>(),
        360,
        &rows,
    );
}

#[test]
fn command_layout() {
    let rows = fields!(Command;
        seq: "u64" = 0, 8;
        kind: "u32" = 8, 4;
        source: "u32" = 12, 4;
    );
    check(
        "Command",
        size_of::<Command>(),
        align_of::<Command>(),
        16,
        &rows,
    );
}

#[test]
fn command_result_layout() {
    let rows = fields!(CommandResult;
        seq: "u64" = 0, 8;
        tick: "u64" = 8, 8;
        kind: "u32" = 16, 4;
        source: "u32" = 20, 4;
        accepted: "u32" = 24, 4;
        reason: "u32" = 28, 4;
        state: "u32" = 32, 4;
        _pad: "u32" = 36, 4;
    );
    check(
        "CommandResult",
        size_of::<CommandResult>(),
        align_of::<CommandResult>(),
        40,
        &rows,
    );
}

#[test]
fn frame_header_layout() {
    let rows = fields!(FrameHeader;
        seq: "u64" = 0, 8;
        mono_ns: "u64" = 8, 8;
        robot_time: "f64" = 16, 8;
        tick: "u64" = 24, 8;
        width: "u32" = 32, 4;
        height: "u32" = 36, 4;
        stride: "u32" = 40, 4;
        format: "u32" = 44, 4;
        camera_id: "u32" = 48, 4;
        _pad: "u32" = 52, 4;
        camera: "[u8; 32]" = 56, 32;
    );
    check(
        "FrameHeader",
        size_of::<FrameHeader>(),
        align_of::<FrameHeader>(),
        88,
        &rows,
    );
}

#[test]
fn type_names_are_explicit_and_versioned() {
    // SAFETY: type_name is unsafe only because implementers promise uniqueness.
    unsafe {
        assert_eq!(Observation::type_name(), "s2s::Observation/v1");
        assert_eq!(Action::type_name(), "s2s::Action/v1");
        assert_eq!(StepRecord::type_name(), "s2s::StepRecord/v1");
        assert_eq!(ControllerStatus::type_name(), "s2s::ControllerStatus/v4");
        assert_eq!(CommandResult::type_name(), "s2s::CommandResult/v1");
        assert_eq!(Command::type_name(), "s2s::Command/v1");
        assert_eq!(FrameHeader::type_name(), "s2s::FrameHeader/v1");
    }
}
