//! The sketch pad in a real browser: headless Debian `chromium` driven over
//! the DevTools protocol draws a stroke in each view with pointer events
//! (mouse in one view, touch in the other), saves, and checks the saved
//! sketch JSON holds exactly the drawn points; presses generate and checks
//! the overlays appear on the canvases and that `generated.json` is what
//! `s2s-learner generate --sketch` writes for the saved sketch; checks that
//! bad input is refused with a message and changes nothing; places an end
//! dot in the magnifier and checks where it lands. The camera
//! images and calibration are the simulator's (`s2s-hil-sim` started just
//! for its snapshots). A screenshot of the page with the overlays is written
//! to `$S2S_PAD_SCREENSHOT` when set (how `docs/pad.png` was made).
//!
//! Skipped, saying why, only where no chromium is installed.
//! Build the binaries first: `cargo build --workspace --bins` (./dev test does).

mod cdp;

use s2s_tests::{ChildGuard, bin, free_port};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The simulator, just long enough to write calibration.json and (where EGL
/// works) the two snapshots.
fn sim_images(dir: &Path) {
    let mut cmd = Command::new(bin("s2s-hil-sim"));
    cmd.args([
        "--host",
        "127.0.0.1",
        "--rtde-port",
        "0",
        "--script-port",
        "0",
    ])
    .args(["--dashboard-port", "0", "--gripper-port", "0", "--lockstep"])
    .args(["--task", "button-press", "--seed", "3"])
    .arg("--out-dir")
    .arg(dir)
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    let mut g = ChildGuard::spawn("s2s-hil-sim", &mut cmd).expect("spawn s2s-hil-sim");
    let cal = dir.join("calibration.json");
    let until = Instant::now() + Duration::from_secs(60);
    while !cal.is_file() {
        assert!(g.is_running(), "the simulator exited");
        assert!(
            Instant::now() < until,
            "no calibration.json from the simulator"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    // Snapshots need EGL; without it the pad draws on black canvases.
    let names: Vec<String> = serde_json::from_str::<Value>(&std::fs::read_to_string(&cal).unwrap())
        .unwrap()
        .as_array()
        .unwrap()
        .iter()
        .take(2)
        .map(|c| c["name"].as_str().unwrap().to_string())
        .collect();
    let until = Instant::now() + Duration::from_secs(20);
    while !names.iter().all(|n| dir.join(format!("{n}.png")).is_file()) {
        if Instant::now() > until {
            eprintln!("no snapshots from the simulator (EGL unavailable?): drawing on black");
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn points(v: &Value) -> Vec<[f64; 2]> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| [p[0].as_f64().unwrap(), p[1].as_f64().unwrap()])
        .collect()
}

fn assert_same_points(got: &[[f64; 2]], want: &[[f64; 2]], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: {got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!(
            (g[0] - w[0]).abs() < 1e-6 && (g[1] - w[1]).abs() < 1e-6,
            "{what}: {g:?} vs {w:?}"
        );
    }
}

/// The page's message line.
fn msg(b: &mut cdp::Browser) -> String {
    b.eval("document.getElementById('msg').textContent")
        .as_str()
        .unwrap_or_default()
        .to_string()
}

#[test]
fn pad_draws_saves_the_stroke_and_shows_the_generated_overlays() {
    let browser = match cdp::find_browser() {
        Ok(p) => p,
        Err(why) => {
            println!("SKIPPED pad_browser: {why}");
            return;
        }
    };
    let dir = std::env::temp_dir().join(format!(
        "s2s-pad-browser-{}-{}",
        std::process::id(),
        free_port()
    ));
    let sim_dir = dir.join("sim");
    let out = dir.join("pad");
    std::fs::create_dir_all(&sim_dir).unwrap();
    sim_images(&sim_dir);

    let log = dir.join("pad.log");
    let (_pad, url) = cdp::spawn_pad(
        &bin("s2s-learner"),
        &[
            "--images",
            sim_dir.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--include-mean",
            "--seed",
            "7",
        ],
        &log,
    );
    let mut b = cdp::Browser::start(&browser, &dir.join("profile"), 1280, 900);
    b.goto(&url, "window.pad && window.pad.ready");
    let cfg = b.eval("pad.cfg");
    assert_eq!(cfg["problems"], serde_json::json!([]), "{cfg}");
    let cams: Vec<String> = cfg["views"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["camera"].as_str().unwrap().to_string())
        .collect();

    // Bad input, refused with a message, nothing written.
    b.click("save");
    assert!(msg(&mut b).contains("nothing drawn"), "{}", msg(&mut b));
    let r0 = cdp::canvas_rect(&mut b, 0);
    let r1 = cdp::canvas_rect(&mut b, 1);
    // The stroke the simulator's arm could follow: from above the table's
    // middle down and to the side (image px of each view).
    let line = |a: [f64; 2], z: [f64; 2], n: usize| -> Vec<[f64; 2]> {
        (0..n)
            .map(|i| {
                let t = i as f64 / (n - 1) as f64;
                [a[0] + (z[0] - a[0]) * t, a[1] + (z[1] - a[1]) * t]
            })
            .collect()
    };
    let (c0, want0) = cdp::stroke_for(r0, &line([200.0, 150.0], [260.0, 330.0], 25));
    b.mouse_stroke(&c0);
    b.click("generate");
    assert!(msg(&mut b).contains("has no stroke"), "{}", msg(&mut b));
    // The server refuses one view alone too, naming the missing one.
    let one_view = b.eval(
        "fetch('/api/generate', {method: 'POST', body: JSON.stringify({gradient: false, views: [{camera: pad.cfg.views[0].camera, width: pad.cfg.views[0].width, height: pad.cfg.views[0].height, points: pad.strokes[0]}]})}).then(r => r.json())",
    );
    assert!(
        one_view["error"]
            .as_str()
            .unwrap()
            .contains(&format!("{:?} is missing", cams[1])),
        "{one_view}"
    );
    // A stroke that leaves the image (the pointer is captured): refused.
    let (c_out, _) = cdp::stroke_for(r1, &line([300.0, 200.0], [470.0, 200.0], 5));
    let mut c_out = c_out;
    c_out.push([r1[0] + r1[2] * 480.0 + 40.0, c_out[0][1]]);
    b.mouse_stroke(&c_out);
    b.click("save");
    b.wait_for(
        "document.getElementById('msg').textContent.includes('saved')",
        Duration::from_secs(20),
    );
    let m = msg(&mut b);
    assert!(m.contains("not saved") && m.contains("outside"), "{m}");
    assert!(
        !out.join("sketch.json").exists(),
        "a refused sketch was written"
    );

    // The real strokes: view 1 by touch (replaces the bad one), then undo
    // a stray stroke.
    let (c1, want1) = cdp::stroke_for(r1, &line([250.0, 140.0], [180.0, 310.0], 30));
    b.touch_stroke(&c1);
    assert_same_points(&points(&b.eval("pad.strokes[1]")), &want1, "touch stroke");
    let (stray, _) = cdp::stroke_for(r1, &line([50.0, 50.0], [90.0, 60.0], 5));
    b.mouse_stroke(&stray);
    b.click("undo");
    assert_same_points(&points(&b.eval("pad.strokes[1]")), &want1, "after undo");

    b.click("save");
    b.wait_for(
        "document.getElementById('msg').textContent.includes('saved')",
        Duration::from_secs(20),
    );
    assert!(msg(&mut b).starts_with("saved"), "{}", msg(&mut b));
    let saved: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sketch.json")).unwrap()).unwrap();
    assert_eq!(saved["gradient"], false);
    let views = saved["views"].as_array().unwrap();
    assert_eq!(views.len(), 2);
    for (i, want) in [&want0, &want1].into_iter().enumerate() {
        let v = views
            .iter()
            .find(|v| v["camera"] == cams[i].as_str())
            .unwrap();
        assert_eq!(v["width"], cfg["views"][i]["width"]);
        assert_same_points(&points(&v["points"]), want, &format!("saved view {i}"));
    }
    // Clear, then load the saved sketch back.
    b.click("clear");
    assert_eq!(b.eval("pad.strokes[0].length + pad.strokes[1].length"), 0);
    b.click("load");
    b.wait_for("pad.strokes[0].length > 0", Duration::from_secs(20));
    assert_same_points(&points(&b.eval("pad.strokes[0]")), &want0, "loaded view 0");
    assert_same_points(&points(&b.eval("pad.strokes[1]")), &want1, "loaded view 1");

    // Generate: the overlays appear, drawn in their colours on both views.
    b.click("generate");
    b.wait_for("pad.preview !== null", Duration::from_secs(60));
    let p = b.eval("pad.preview");
    assert_eq!(p["overlays"][0].as_array().unwrap().len(), 3, "m = 3");
    assert_eq!(p["overlays"][1].as_array().unwrap().len(), 3);
    assert!(
        p["file"]["anchor"].is_object(),
        "end-point anchoring is on by default"
    );
    assert!(p["errors"]["end_max_mm"].as_f64().unwrap() < 1e-3, "{p}");
    assert!(p["spread_max_mm"].as_f64().unwrap() > 0.0, "{p}");
    for v in 0..2 {
        // The last overlay (drawn on top) at its middle point is white
        // (OVERLAY[2]), and that pixel is not white without the overlays.
        let px = b.eval(&format!(
            "(() => {{ const c = document.getElementById('view{v}').getContext('2d'); const q = pad.preview.overlays[{v}][2][50]; \
             const at = () => Array.from(c.getImageData(Math.floor(q[0] + 0.5), Math.floor(q[1] + 0.5), 1, 1).data.slice(0, 3)); \
             const on = at(); const p = pad.preview; pad.preview = null; redrawAll(); const off = at(); pad.preview = p; redrawAll(); return [on, off]; }})()"
        ));
        let on: Vec<i64> = px[0]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap())
            .collect();
        let off: Vec<i64> = px[1]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_i64().unwrap())
            .collect();
        assert!(
            on.iter().all(|&x| x > 230),
            "view {v}: overlay pixel {on:?}"
        );
        assert_ne!(on, off, "view {v}: the overlay changed nothing");
    }
    assert!(
        b.eval("document.getElementById('stats').textContent")
            .as_str()
            .unwrap()
            .contains("3D spread")
    );
    // generated.json is what `generate --sketch` writes for the saved sketch.
    let cli_out = dir.join("cli-generated.json");
    let st = Command::new(bin("s2s-learner"))
        .args(["generate", "--model"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../learner/models/sim-reach-v1"))
        .arg("--calibration")
        .arg(sim_dir.join("calibration.json"))
        .arg("--sketch")
        .arg(out.join("sketch.json"))
        .args(["--include-mean", "--seed", "7", "--out"])
        .arg(&cli_out)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(st.success());
    let read =
        |p: &Path| -> Value { serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap() };
    assert_eq!(read(&out.join("generated.json")), read(&cli_out));

    // Recording without a controller: refused, saying why.
    b.click("record");
    b.click("confirm-yes");
    b.wait_for(
        "document.getElementById('msg').textContent.includes('not recording')",
        Duration::from_secs(20),
    );
    assert!(
        msg(&mut b).contains("without --namespace"),
        "{}",
        msg(&mut b)
    );

    let png = b.screenshot();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    if let Ok(p) = std::env::var("S2S_PAD_SCREENSHOT") {
        std::fs::write(&p, &png).unwrap();
        println!("screenshot: {p}");
    }
    // The end dot of view 0, placed in the magnifier: a click near the end
    // opens it, a click in it moves the dot there, DOT_ZOOM times finer
    // than a click on the view, and pulls the stroke's tail along.
    b.click("dot-end");
    let end0 = *want0.last().unwrap();
    let (near, _) = cdp::stroke_for(r0, &[end0]);
    b.mouse_stroke(&near);
    b.wait_for(
        "!document.getElementById('zoombox').hidden",
        Duration::from_secs(10),
    );
    let z = b.eval("[pad.zoom.ox, pad.zoom.oy, pad.zoom.size, pad.cfg.dot_zoom]");
    let z = cdp::f64s(&z);
    let (ox, oy, size, zoom) = (z[0], z[1], z[2], z[3]);
    assert_eq!(zoom, 4.0, "the pad's magnifier is sketch::DOT_ZOOM");
    let zr = b.eval(
        "(() => { const c = document.getElementById('zoom'); const r = c.getBoundingClientRect(); return [r.left, r.top, r.width / c.width, r.height / c.height, c.width / pad.zoom.size]; })()",
    );
    let zr = cdp::f64s(&zr);
    let k = zr[4];
    assert!((k - zoom).abs() < 1e-9, "magnifier scale {k}");
    // where the person means the dot to be: 3.3 px right of and 2.1 px
    // above the stroke's end (image px)
    let meant = [end0[0] + 3.3, end0[1] - 2.1];
    let client = [
        (zr[0] + (meant[0] + 0.5 - ox) * k * zr[2]).round(),
        (zr[1] + (meant[1] + 0.5 - oy) * k * zr[3]).round(),
    ];
    let placed = [
        ox + (client[0] - zr[0]) / zr[2] / k - 0.5,
        oy + (client[1] - zr[1]) / zr[3] / k - 0.5,
    ];
    b.mouse_stroke(&[client]);
    b.wait_for(
        "document.getElementById('msg').textContent.includes('dot of')",
        Duration::from_secs(20),
    );
    assert!(msg(&mut b).contains("end dot of"), "{}", msg(&mut b));
    let after = points(&b.eval("pad.strokes[0]"));
    assert_eq!(after.len(), want0.len());
    let last = *after.last().unwrap();
    assert!(
        (last[0] - placed[0]).abs() < 1e-9 && (last[1] - placed[1]).abs() < 1e-9,
        "end dot {last:?}, clicked {placed:?}"
    );
    // a click in the magnifier lands within 1/k px (one CSS px) of the meant point
    assert!(
        (placed[0] - meant[0]).abs() <= 0.5 / (k * zr[2]) + 1e-9
            && (placed[1] - meant[1]).abs() <= 0.5 / (k * zr[3]) + 1e-9,
        "placed {placed:?} meant {meant:?}"
    );
    assert_same_points(
        &after[..18],
        &want0[..18],
        "the stroke before its last quarter",
    );
    assert_eq!(
        b.eval("pad.preview === null && document.getElementById('record').disabled"),
        true
    );
    assert!(
        b.eval("document.getElementById('stats').textContent")
            .as_str()
            .unwrap()
            .contains("press Generate again"),
        "a stale preview says so"
    );
    assert!(size > 0.0 && b.eval("document.getElementById('zoombox').hidden") == true);
    // Undo takes the dot back.
    b.click("undo");
    assert_same_points(
        &points(&b.eval("pad.strokes[0]")),
        &want0,
        "undo of the dot",
    );
    // A dot off the image: refused, naming it.
    let off = b.eval(
        "fetch('/api/dot', {method: 'POST', body: JSON.stringify({camera: pad.cfg.views[0].camera, points: pad.strokes[0], dot: 'end', to: [9999, 3]})}).then(r => r.json())",
    );
    assert!(off["error"].as_str().unwrap().contains("outside"), "{off}");

    let _ = std::fs::remove_dir_all(&dir);
}
