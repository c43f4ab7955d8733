//! The sketch pad against the simulator: the real `s2s-hil-sim --lockstep`,
//! the real controller, `s2s-learner pad` and headless Debian `chromium`
//! driven over the DevTools protocol. Scripted pointer events draw a
//! reachable path (the projection `collect sketch` makes of a 3D path from
//! the home TCP down towards the table) in both views → generate → record
//! demos (with the page's confirmation) → one demo file per trajectory, as
//! `collect run` writes them for that sketch: the header's trajectory is the
//! one `s2s-learner generate --sketch` makes of the recorded sketch, every
//! file complete. Then: stop stops a second recording; a protective stop
//! shows the operator's way out (`ctl clear-fault`) on the page and the page
//! refuses to record.
//!
//! Skipped, saying why, only where no chromium is installed.
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

mod cdp;

use s2s_tests::{Sim, bin, free_port, unique_namespace};
use serde_json::Value;
use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

fn read(p: &Path) -> Value {
    serde_json::from_str(
        &std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

fn dashboard(addr: std::net::SocketAddr, line: &str) -> String {
    let s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut r = BufReader::new(s.try_clone().unwrap());
    let mut g = String::new();
    r.read_line(&mut g).unwrap();
    (&s).write_all(format!("{line}\n").as_bytes()).unwrap();
    let mut reply = String::new();
    r.read_line(&mut reply).unwrap();
    reply
}

#[test]
fn pad_draws_generates_and_records_one_demo_per_trajectory_through_the_controller() {
    let browser = match cdp::find_browser() {
        Ok(p) => p,
        Err(why) => {
            println!("SKIPPED pad_sim: {why}");
            return;
        }
    };
    let ns = unique_namespace("pad");
    let dir = std::env::temp_dir().join(format!(
        "s2s-pad-sim-{}-{}",
        std::process::id(),
        free_port()
    ));
    let sim_dir = dir.join("sim");
    let out = dir.join("pad");
    std::fs::create_dir_all(&sim_dir).unwrap();
    let sim = Sim::spawn(
        &sim_dir,
        &[
            "--task",
            "button-press",
            "--seed",
            "3",
            "--lockstep",
            "--lockstep-rate",
            "7.5",
        ],
    );
    let config = s2s_tests::lockstep_config(
        false,
        1.0,
        "max_steps = 200\nscene_reset = \"dashboard\"\nscene_reset_command = \"sim reset 3\"",
    );
    let _controller = sim.spawn_controller(&dir, &config, &ns);
    let controller_log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();
    let cal = sim_dir.join("calibration.json");

    // The person's path, as image points of both views: from the home TCP
    // down towards the table (what `collect sketch` projects).
    let scripted = dir.join("scripted.json");
    let st = Command::new(bin("s2s-learner"))
        .args(["collect", "sketch", "--calibration"])
        .arg(&cal)
        .args([
            "--start=-0.30,-0.10,0.25",
            "--end=-0.27,-0.06,0.10",
            "--out",
        ])
        .arg(&scripted)
        .arg("--path-out")
        .arg(dir.join("scripted-path.json"))
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success(), "collect sketch");
    let scripted = read(&scripted);

    let log = dir.join("pad.log");
    let (_pad, url) = cdp::spawn_pad(
        &bin("s2s-learner"),
        &[
            "--images",
            sim_dir.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--namespace",
            &ns,
            "--settle-ticks",
            "8",
            "--collect-timeout",
            "30",
        ],
        &log,
    );
    let mut b = cdp::Browser::start(&browser, &dir.join("profile"), 1280, 900);
    b.goto(&url, "window.pad && window.pad.ready");
    // The controller's state arrives over server-sent events.
    b.wait_for(
        "pad.live && pad.live.controller.running && ['Hold', 'Servo'].includes(pad.live.controller.state)",
        Duration::from_secs(120),
    );
    assert!(
        b.eval("document.getElementById('ctl-pill').textContent")
            .as_str()
            .unwrap()
            .contains("Hold")
    );

    let mut drawn = Vec::new();
    for i in 0..2 {
        let cam = b.eval(&format!("pad.cfg.views[{i}].camera"));
        let v = scripted["views"]
            .as_array()
            .unwrap()
            .iter()
            .find(|v| v["camera"] == cam)
            .unwrap();
        let pts: Vec<[f64; 2]> = v["points"]
            .as_array()
            .unwrap()
            .iter()
            .step_by(4)
            .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
            .collect();
        let rect = cdp::canvas_rect(&mut b, i);
        let (client, image) = cdp::stroke_for(rect, &pts);
        b.mouse_stroke(&client);
        drawn.push(image);
    }
    b.click("generate");
    b.wait_for("pad.preview !== null", Duration::from_secs(60));
    let m = b
        .eval("pad.preview.file.trajectories.length")
        .as_u64()
        .unwrap() as usize;
    assert_eq!(m, 3);
    b.click("record");
    assert_eq!(
        b.eval("document.getElementById('confirm').hidden"),
        false,
        "a confirmation first"
    );
    b.click("confirm-yes");
    b.wait_for("pad.live.record.running || pad.live.record.done > 0 || document.getElementById('msg').textContent.includes('not recording')", Duration::from_secs(20));
    b.wait_for(
        "!pad.live.record.running && pad.live.record.message && !pad.live.record.message.startsWith('recording')",
        Duration::from_secs(600),
    );
    let rec = b.eval("pad.live.record");
    let demos = out.join("demos-001");
    assert!(
        rec["message"]
            .as_str()
            .unwrap()
            .starts_with("recorded 3 demos"),
        "{rec}\ncollect log:\n{}\ncontroller log:\n{}",
        std::fs::read_to_string(demos.join("collect.log")).unwrap_or_default(),
        controller_log()
    );

    // One demo file per trajectory, as `collect run` writes them for this
    // sketch: the recorded sketch is the drawn one, the trajectories those
    // `generate --sketch` makes of it.
    let sketch = read(&demos.join("sketch.json"));
    for (i, want) in drawn.iter().enumerate() {
        let cam = b.eval(&format!("pad.cfg.views[{i}].camera"));
        let v = sketch["views"]
            .as_array()
            .unwrap()
            .iter()
            .find(|v| v["camera"] == cam)
            .unwrap();
        let got = v["points"].as_array().unwrap();
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert!(
                (g[0].as_f64().unwrap() - w[0]).abs() < 1e-6
                    && (g[1].as_f64().unwrap() - w[1]).abs() < 1e-6
            );
        }
    }
    let cli = dir.join("cli-generated.json");
    let st = Command::new(bin("s2s-learner"))
        .args(["generate", "--model"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../learner/models/sim-reach-v1"))
        .arg("--calibration")
        .arg(&cal)
        .arg("--sketch")
        .arg(demos.join("sketch.json"))
        .arg("--out")
        .arg(&cli)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    let cli = read(&cli);
    assert_eq!(read(&demos.join("generated.json")), cli);
    let summary = read(&demos.join("collect.json"));
    assert_eq!(summary["demos"].as_array().unwrap().len(), m, "{summary}");
    let mut files: Vec<String> = std::fs::read_dir(&demos)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("demo-"))
        .collect();
    files.sort();
    assert_eq!(
        files,
        ["demo-000.jsonl", "demo-001.jsonl", "demo-002.jsonl"]
    );
    for (i, f) in files.iter().enumerate() {
        let lines: Vec<Value> = std::fs::read_to_string(demos.join(f))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        let h = &lines[0];
        assert_eq!(h["type"], "header");
        assert_eq!(h["version"], 1);
        assert_eq!(h["demo"], i);
        assert_eq!(h["namespace"], ns.as_str());
        assert_eq!(
            h["trajectory"], cli["trajectories"][i],
            "demo {i}: the generated trajectory"
        );
        assert_eq!(
            h["trajectory_file"].as_str().unwrap(),
            demos.join("generated.json").display().to_string()
        );
        let end = lines.last().unwrap();
        assert_eq!(end["type"], "end", "{f} is complete");
        let outcome = end["outcome"].as_str().unwrap();
        assert!(["completed", "success"].contains(&outcome), "{f}: {end}");
        let steps = lines.iter().filter(|l| l["type"] == "step").count();
        assert_eq!(end["steps"].as_u64().unwrap() as usize, steps);
        assert_eq!(lines[1]["action"]["policy_version"], i + 1);
    }

    // Stop: a second recording stops on the button (SIGINT to collect run).
    b.click("record");
    b.click("confirm-yes");
    b.wait_for("pad.live.record.running", Duration::from_secs(20));
    b.click("stop");
    b.wait_for("!pad.live.record.running", Duration::from_secs(120));
    let rec = b.eval("pad.live.record");
    assert!(
        rec["message"].as_str().unwrap().starts_with("stopped"),
        "{rec}"
    );

    // A protective stop: the page shows the operator's way out and refuses
    // to record; it has no way to clear the fault.
    let reply = dashboard(sim.dashboard, "sim protective_stop");
    assert!(reply.contains("Protective stop"), "{reply}");
    b.wait_for(
        "pad.live.controller.state === 'Fault'",
        Duration::from_secs(60),
    );
    b.wait_for(
        "!document.getElementById('wayout').hidden",
        Duration::from_secs(10),
    );
    let w = b.eval("document.getElementById('wayout').textContent");
    assert!(
        w.as_str()
            .unwrap()
            .contains("s2s-controller ctl clear-fault"),
        "{w}"
    );
    b.click("record");
    b.click("confirm-yes");
    b.wait_for(
        "document.getElementById('msg').textContent.includes('not recording')",
        Duration::from_secs(20),
    );
    let m = b.eval("document.getElementById('msg').textContent");
    assert!(m.as_str().unwrap().contains("ctl clear-fault"), "{m}");
    assert_eq!(
        b.eval("pad.live.controller.state"),
        "Fault",
        "still in fault"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
