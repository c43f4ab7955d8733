//! The dashboard server (29999): UR's line protocol plus sim-only commands.
//!
//! UR commands: `power on`, `power off`, `brake release`, `play`, `stop`,
//! `pause` (`play` resumes), `load <program>` / `get loaded program` (the
//! one program is the servo script last uploaded on the script port, named
//! `s2s_servo.script`; any other name is "File not found"), `unlock
//! protective stop` (refused within 5 s of the stop), `close safety popup`, `close popup`, `robotmode`, `safetystatus`,
//! `safetymode`, `programState`, `running`, `is in remote control`,
//! `PolyscopeVersion`, `get robot model`, `get serial number`,
//! `restart safety`, `quit`.
//!
//! Sim-only (`sim …`): `reset [seed]`, `randomise [seed]` (same),
//! `reset_robot`, `protective_stop`, `estop`, `estop release`,
//! `stall_rtde <ms>`, `drop_connections`, `latency <ms>`, `snapshot`,
//! `status`, `success`, `quit`, `help`.

use crate::model::Task;
use crate::requests::{Ctx, Envelope, Request, Shared, ask};
use crate::sim::{Sim, StopCause};
use crate::state::RuntimeState;
use std::net::TcpListener;
use std::sync::atomic::Ordering;
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

/// What the server sends on connect.
pub const GREETING: &str = "Connected: Universal Robots Dashboard Server";

/// Serves the dashboard.
pub fn spawn(listener: TcpListener, tx: mpsc::Sender<Envelope>, shared: Arc<Shared>) {
    let tx = std::sync::Mutex::new(tx);
    crate::netutil::accept_loop("dashboard", listener, shared, move |stream, shared| {
        let tx = match tx.lock() {
            Ok(t) => t.clone(),
            Err(p) => p.into_inner().clone(),
        };
        crate::netutil::serve_lines(
            "dashboard",
            stream,
            shared,
            Some(GREETING),
            &tx,
            |tx, line| {
                let l = line.trim();
                if l.eq_ignore_ascii_case("quit") {
                    return Ok(None);
                }
                if l.chars().any(|c| c.is_control()) {
                    return Err("Could not understand: control characters in the command".into());
                }
                ask(tx, Request::Dashboard(l.to_string())).map(Some)
            },
        );
    });
}

/// The name the dashboard gives the uploaded servo program.
pub const PROGRAM_NAME: &str = "s2s_servo.script";

/// `load <program>`: programs come from the script port, so the only one
/// there is to load is the servo program last uploaded (stopped first if
/// it runs, as loading replaces the running program on a UR).
fn load(sim: &mut Sim, name: &str) -> String {
    if name.is_empty() {
        return "File not found: ".into();
    }
    let base = name.rsplit('/').next().unwrap_or(name);
    if sim.program().is_none() || !base.eq_ignore_ascii_case(PROGRAM_NAME) {
        return format!("File not found: {name}");
    }
    sim.stop_program();
    format!("Loading program: {name}")
}

const SIM_HELP: &str = "sim commands: reset [seed] | randomise [seed] | reset_robot | protective_stop | estop | estop release | stall_rtde <ms> | drop_connections | latency <ms> | snapshot | status | success | quit";

/// Executes one dashboard line on the physics thread.
pub fn execute(sim: &mut Sim, ctx: &mut Ctx<'_>, line: &str) -> String {
    let lower = line.to_ascii_lowercase();
    let words: Vec<&str> = lower.split_whitespace().collect();
    if words.first() == Some(&"sim") {
        return execute_sim(sim, ctx, &words[1..]);
    }
    if words.first() == Some(&"load") {
        let name = line.trim()[4..].trim();
        return load(sim, name);
    }
    match lower.as_str() {
        "get loaded program" => match sim.program() {
            Some(_) => format!("Loaded program: {PROGRAM_NAME}"),
            None => "No program loaded".into(),
        },
        "power on" => {
            if sim.power_on() {
                "Powering on".into()
            } else {
                "Failed to execute: power on (emergency stop active)".into()
            }
        }
        "power off" => {
            sim.power_off();
            "Powering off".into()
        }
        "brake release" => {
            if sim.brake_release() {
                "Brake releasing".into()
            } else {
                "Failed to execute: brake release (robot is powered off)".into()
            }
        }
        "play" => match sim.play() {
            Ok(()) => "Starting program".into(),
            Err(e) => {
                tracing::info!("dashboard play refused: {e}");
                "Failed to execute: play".into()
            }
        },
        "stop" => {
            if sim.stop_program() {
                "Stopped".into()
            } else {
                "Failed to execute: stop".into()
            }
        }
        "pause" => {
            if sim.pause_program() {
                "Pausing program".into()
            } else {
                "Failed to execute: pause".into()
            }
        }
        "unlock protective stop" => match sim.unlock_protective_stop() {
            Ok(()) => "Protective stop releasing".into(),
            Err(e) => e.to_string(),
        },
        "close safety popup" => "closing safety popup".into(),
        "close popup" => "closing popup".into(),
        "robotmode" => format!("Robotmode: {}", sim.robot_mode().dashboard_name()),
        "safetystatus" => format!("Safetystatus: {}", sim.safety_mode().dashboard_name()),
        "safetymode" => format!("Safetymode: {}", sim.safety_mode().dashboard_name()),
        "programstate" => {
            let name = if sim.program().is_some() {
                PROGRAM_NAME
            } else {
                "<unnamed>"
            };
            match sim.runtime_state() {
                RuntimeState::Playing => format!("PLAYING {name}"),
                RuntimeState::Pausing | RuntimeState::Paused => format!("PAUSED {name}"),
                _ => format!("STOPPED {name}"),
            }
        }
        "running" => format!(
            "Program running: {}",
            sim.runtime_state() == RuntimeState::Playing
        ),
        "is in remote control" => "true".into(),
        "polyscopeversion" => "URSoftware 5.15.0.12345 (s2s-hil-sim)".into(),
        "get robot model" => "UR3".into(),
        "get serial number" => "20000000000 (s2s-hil-sim)".into(),
        "restart safety" => "Restarting safety".into(),
        _ => format!("Could not understand: '{line}'"),
    }
}

fn execute_sim(sim: &mut Sim, ctx: &mut Ctx<'_>, args: &[&str]) -> String {
    let num = |i: usize| args.get(i).and_then(|s| s.parse::<u64>().ok());
    match args.first().copied() {
        Some("reset" | "randomise" | "randomize") => {
            if args.len() > 1 && num(1).is_none() {
                return format!("sim: bad seed {:?}", args[1]);
            }
            let seed = sim.reset_scene(num(1));
            let [x, y] = sim.scene().main_xy;
            if let Some(s) = ctx.snapshotter.as_ref() {
                s.request(sim, ctx.out_dir);
            }
            if sim.scene().task() == Task::PickPlace {
                let [px, py] = sim.scene().plate_xy;
                format!(
                    "Scene reset: seed {seed}, object at ({x:.4}, {y:.4}), plate at ({px:.4}, {py:.4})"
                )
            } else {
                format!("Scene reset: seed {seed}, object at ({x:.4}, {y:.4})")
            }
        }
        Some("reset_robot") => {
            sim.reset_robot();
            "Robot at home".into()
        }
        Some("protective_stop") => {
            sim.protective_stop(StopCause::Injected);
            "Protective stop injected".into()
        }
        Some("estop") if args.get(1) == Some(&"release") => {
            if sim.release_emergency_stop() {
                "Emergency stop released (power on and brake release to continue)".into()
            } else {
                "sim: no emergency stop to release".into()
            }
        }
        Some("estop") => {
            sim.emergency_stop();
            "Emergency stop injected".into()
        }
        Some("stall_rtde") => match num(1) {
            Some(ms) => {
                ctx.effects.stall_until = Some(Instant::now() + Duration::from_millis(ms));
                format!("RTDE outputs stalled for {ms} ms (wall time)")
            }
            None => "sim: stall_rtde <ms>".into(),
        },
        Some("latency") => match num(1) {
            Some(ms) if ms <= 1000 => {
                ctx.effects.latency = ms as f64 / 1000.0;
                format!("RTDE latency {ms} ms each way (robot time)")
            }
            _ => "sim: latency <ms> (0…1000)".into(),
        },
        Some("drop_connections") => {
            let n = ctx.rtde.clients();
            ctx.rtde.drop_clients();
            ctx.shared.drop_generation.fetch_add(1, Ordering::SeqCst);
            format!("Dropped {n} RTDE clients and every script/gripper/dashboard connection")
        }
        Some("snapshot") => match ctx.snapshotter.as_ref() {
            Some(s) => format!(
                "Snapshots requested: {}",
                s.request(sim, ctx.out_dir)
                    .iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            ),
            None => "sim: snapshots are off (no EGL offscreen rendering)".into(),
        },
        Some("success") => sim.success().to_string(),
        Some("status") => {
            let p = crate::kin::to_ur_pose(&sim.tcp_pose());
            format!(
                "t={:.3} task={:?} seed={} success={} robot_mode={} safety={} runtime_state={} tcp=[{:.4},{:.4},{:.4}] gripper={:.4} depth={:.4}",
                sim.time(),
                sim.scene().task(),
                sim.scene().seed(),
                sim.success(),
                sim.robot_mode().dashboard_name(),
                sim.safety_mode().dashboard_name(),
                sim.runtime_state().code(),
                p[0],
                p[1],
                p[2],
                sim.gripper_opening(),
                sim.scene().press_depth(sim.data()),
            )
        }
        Some("quit") => {
            ctx.shared.shutdown.store(true, Ordering::SeqCst);
            "Simulator shutting down".into()
        }
        _ => SIM_HELP.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::program::ServoProgram;
    use crate::sim::SimConfig;

    #[test]
    fn load_knows_only_the_uploaded_servo_program() {
        let mut sim = Sim::new(SimConfig::default()).unwrap();
        assert_eq!(
            load(&mut sim, "s2s_servo.script"),
            "File not found: s2s_servo.script"
        );
        sim.start_program(ServoProgram::parse(s2s_rtde::servo_contract::SCRIPT).unwrap())
            .unwrap();
        assert_eq!(sim.runtime_state(), RuntimeState::Playing);
        assert_eq!(load(&mut sim, "other.urp"), "File not found: other.urp");
        assert_eq!(sim.runtime_state(), RuntimeState::Playing);
        assert_eq!(
            load(&mut sim, "/programs/S2S_SERVO.script"),
            "Loading program: /programs/S2S_SERVO.script"
        );
        assert_eq!(sim.runtime_state(), RuntimeState::Stopped);
        // play starts the loaded program again.
        sim.play().unwrap();
        assert_eq!(sim.runtime_state(), RuntimeState::Playing);
        assert_eq!(load(&mut sim, ""), "File not found: ");
    }
}
