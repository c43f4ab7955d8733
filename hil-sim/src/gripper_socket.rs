//! The Robotiq URCap gripper socket (port 63352): `SET ACT 1`, `SET GTO 1`,
//! `SET POS n`, `SET SPE n`, `SET FOR n` (several pairs per line allowed) →
//! `ack`; `GET POS|PRE|STA|OBJ|FLT|ACT|GTO|SPE|FOR` → `POS 123`. Anything
//! else closes the connection with a log line.

use crate::requests::{Envelope, Request, Shared, ask};
use crate::sim::{Gripper, Sim};
use std::net::TcpListener;
use std::sync::{Arc, mpsc};

/// Serves the gripper socket.
pub fn spawn(listener: TcpListener, tx: mpsc::Sender<Envelope>, shared: Arc<Shared>) {
    let tx = std::sync::Mutex::new(tx);
    crate::netutil::accept_loop("gripper", listener, shared, move |stream, shared| {
        let tx = match tx.lock() {
            Ok(t) => t.clone(),
            Err(p) => p.into_inner().clone(),
        };
        crate::netutil::serve_lines("gripper", stream, shared, None, &tx, |tx, line| {
            if line.trim().is_empty() {
                return Ok(Some(String::new()));
            }
            ask(tx, Request::Gripper(line.to_string())).map(Some)
        });
    });
}

fn value(v: &str) -> Result<u8, String> {
    v.parse::<u8>()
        .map_err(|_| format!("gripper: value {v:?} is not 0…255"))
}

/// Executes one gripper line on the physics thread.
pub fn execute(sim: &mut Sim, line: &str) -> Result<String, String> {
    let mut it = line.split_whitespace();
    match it.next() {
        Some("SET") => {
            let rest: Vec<&str> = it.collect();
            if rest.is_empty() || !rest.len().is_multiple_of(2) {
                return Err(format!("gripper: SET needs VAR VALUE pairs, got {line:?}"));
            }
            // Validate everything before applying anything.
            let mut pairs = Vec::with_capacity(rest.len() / 2);
            for kv in rest.chunks(2) {
                let v = value(kv[1])?;
                match kv[0] {
                    "ACT" | "GTO" | "ATR" | "ARD" if v > 1 => {
                        return Err(format!("gripper: {} must be 0 or 1", kv[0]));
                    }
                    "ACT" | "GTO" | "POS" | "SPE" | "FOR" | "ATR" | "ARD" | "MOD" => {}
                    other => return Err(format!("gripper: unknown variable {other:?}")),
                }
                pairs.push((kv[0], v));
            }
            let g = sim.gripper_mut();
            for (k, v) in pairs {
                match k {
                    "ACT" => g.activated = v == 1,
                    "GTO" => g.go = v == 1,
                    "POS" => g.pos_request = v,
                    "SPE" => g.speed = v,
                    "FOR" => g.force = v,
                    _ => {}
                }
            }
            Ok("ack".into())
        }
        Some("GET") => {
            let var = it.next().ok_or("gripper: GET needs a variable")?;
            if it.next().is_some() {
                return Err(format!("gripper: GET takes one variable, got {line:?}"));
            }
            let g = *sim.gripper();
            let v: u32 = match var {
                "POS" => Gripper::pos_of_opening(sim.gripper_opening()) as u32,
                "PRE" => g.pos_request as u32,
                "STA" => {
                    if g.activated {
                        3
                    } else {
                        0
                    }
                }
                "OBJ" => sim.gripper_object_status() as u32,
                "FLT" => 0,
                "ACT" => g.activated as u32,
                "GTO" => g.go as u32,
                "SPE" => g.speed as u32,
                "FOR" => g.force as u32,
                other => return Err(format!("gripper: unknown variable {other:?}")),
            };
            Ok(format!("{var} {v}"))
        }
        _ => Err(format!("gripper: expected SET or GET, got {line:?}")),
    }
}
