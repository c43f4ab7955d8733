//! Interop: SDU's `ur-rtde` 1.6.5 (a third-party C++ RTDE client, Python
//! wheel from PyPI) against this crate's server: its default 58-output
//! receive recipe at 500 Hz, a custom recipe at 125 Hz, the I/O interface
//! (digital outputs, registers, speed slider), and its reconnect after the
//! server drops every connection.
//!
//! Needs the wheel in `.native/pytools` (run `scripts/setup-pytools.sh`,
//! which `./dev setup` calls). Without it this test FAILS and says so; it is
//! never silently skipped.
//!
//! ur-rtde always connects to port 30004, so the server binds a loopback
//! address of its own (127.x.y.z:30004) to stay clear of other tests.

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::Duration;

use s2s_rtde::server::{Server, ServerConfig, WallClock};

fn pytools() -> PathBuf {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join(".native/pytools");
    let ok = dir.join("rtde_receive").exists()
        || std::fs::read_dir(&dir)
            .map(|d| {
                d.flatten()
                    .any(|e| e.file_name().to_string_lossy().starts_with("rtde_receive"))
            })
            .unwrap_or(false);
    assert!(
        ok,
        "ur-rtde 1.6.5 is not installed in {}: run `scripts/setup-pytools.sh` (or `./dev setup`) first",
        dir.display()
    );
    dir
}

/// A loopback address unlikely to be used by a concurrent test run.
fn bind_server() -> Server {
    let pid = std::process::id();
    for k in 0..50u32 {
        let n = pid.wrapping_add(k * 7919);
        let ip = std::net::Ipv4Addr::new(
            127,
            10 + (n % 200) as u8,
            ((n >> 8) % 250) as u8,
            2 + ((n >> 16) % 250) as u8,
        );
        let cfg = ServerConfig {
            bind: (ip, 30004).into(),
            ..Default::default()
        };
        if let Ok(s) = Server::bind(cfg, Arc::new(WallClock::default())) {
            return s;
        }
    }
    panic!("no free 127.x.y.z:30004");
}

const SCRIPT: &str = r#"
import sys, time, json
import rtde_receive, rtde_io
host = sys.argv[1]
out = {}
# default recipe: the library's own long list (~58 outputs) at 500 Hz
r = rtde_receive.RTDEReceiveInterface(host, 500.0)
out["connected"] = r.isConnected()
time.sleep(0.3)
out["timestamp"] = r.getTimestamp()
out["actual_q"] = r.getActualQ()
out["tcp"] = r.getActualTCPPose()
out["robot_mode"] = r.getRobotMode()
out["safety_mode"] = r.getSafetyMode()
out["runtime_state"] = r.getRuntimeState()
io = rtde_io.RTDEIOInterface(host, False, True)
out["io_set"] = [
    io.setStandardDigitalOut(2, True),
    io.setToolDigitalOut(1, True),
    io.setConfigurableDigitalOut(3, True),
    io.setInputIntRegister(42, 77),
    io.setInputDoubleRegister(43, 1.5),
    io.setSpeedSlider(0.4),
]
time.sleep(0.3)
out["do2"] = r.getDigitalOutState(2)
# a second receive interface with a custom recipe at 125 Hz
r2 = rtde_receive.RTDEReceiveInterface(host, 125.0, ["timestamp", "actual_q", "output_int_register_24"])
time.sleep(0.2)
out["r2_q"] = r2.getActualQ()
r2.disconnect()
print("PHASE1 " + json.dumps(out), flush=True)
# the test drops every connection on the server side, then says go
sys.stdin.readline()
time.sleep(0.3)
out2 = {}
out2["r_reconnect"] = r.reconnect()
out2["io_reconnect"] = io.reconnect()
time.sleep(0.3)
out2["q_after"] = r.getActualQ()
out2["set_after"] = io.setInputIntRegister(44, 5)
time.sleep(0.2)
io.disconnect()
r.disconnect()
print("RESULT " + json.dumps(out2), flush=True)
"#;

#[test]
fn sdu_ur_rtde_receive_and_io_interfaces_work_against_our_server() {
    let tools = pytools();
    let server = bind_server();
    let host = server.local_addr().ip().to_string();
    server.update(|s| {
        s.timestamp = 12.5;
        s.actual_q = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6];
        s.actual_TCP_pose = [-0.3, -0.2, 0.25, 3.1, 0.0, 0.1];
        s.runtime_state = 2;
    });
    let mut child = Command::new("python3")
        .arg("-c")
        .arg(SCRIPT)
        .arg(&host)
        .env("PYTHONPATH", &tools)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 must be on PATH");
    let mut stdin = child.stdin.take().unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut transcript = String::new();
    let mut next_tagged = |tag: &str| -> Option<String> {
        for l in lines.by_ref() {
            let l = l.ok()?;
            transcript.push_str(&l);
            transcript.push('\n');
            if let Some(rest) = l.strip_prefix(tag) {
                return Some(rest.to_string());
            }
        }
        None
    };
    let phase1 = next_tagged("PHASE1 ");
    let Some(line) = phase1 else {
        let out = child.wait_with_output().unwrap();
        panic!(
            "ur-rtde script failed before PHASE1:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    };
    let has = |needle: &str| line.contains(needle);
    assert!(has(r#""connected": true"#), "{line}");
    assert!(has(r#""timestamp": 12.5"#), "{line}");
    assert!(
        has(r#""actual_q": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]"#),
        "{line}"
    );
    assert!(has(r#""tcp": [-0.3, -0.2, 0.25, 3.1, 0.0, 0.1]"#), "{line}");
    assert!(has(r#""robot_mode": 7"#), "{line}");
    assert!(has(r#""safety_mode": 1"#), "{line}");
    assert!(has(r#""runtime_state": 2"#), "{line}");
    assert!(
        has(r#""io_set": [true, true, true, true, true, true]"#),
        "{line}"
    );
    assert!(has(r#""do2": true"#), "{line}");
    assert!(has(r#""r2_q": [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]"#), "{line}");

    // the controller "restarts": every connection dropped; ur-rtde reconnects
    server.drop_clients();
    server.update(|s| s.actual_q = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    stdin.write_all(b"go\n").unwrap();
    stdin.flush().unwrap();
    let result = next_tagged("RESULT ");
    let status = child.wait().unwrap();
    let mut err = String::new();
    if let Some(mut e) = child.stderr.take() {
        let _ = e.read_to_string(&mut err);
    }
    let Some(line) = result else {
        panic!("ur-rtde script failed after the drop ({status}):\n{transcript}\n{err}");
    };
    let has = |needle: &str| line.contains(needle);
    assert!(has(r#""r_reconnect": true"#), "{line}");
    assert!(has(r#""io_reconnect": true"#), "{line}");
    assert!(
        has(r#""q_after": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]"#),
        "{line}"
    );
    assert!(has(r#""set_after": true"#), "{line}");
    assert!(status.success(), "{status}: {err}");
    assert_eq!(server.io().inputs.input_int_registers[44], 5);

    let io = server.io();
    assert_eq!(io.standard_digital_outputs, 1 << 2);
    assert_eq!(io.tool_digital_outputs, 1 << 1);
    assert_eq!(io.configurable_digital_outputs, 1 << 3);
    assert_eq!(io.inputs.input_int_registers[42], 77);
    assert_eq!(io.inputs.input_double_registers[43], 1.5);
    assert!((io.speed_slider - 0.4).abs() < 1e-12);
    // nobody was closed for malformed input
    assert_eq!(server.stats().protocol_errors, 0);
    std::thread::sleep(Duration::from_millis(100));
}
