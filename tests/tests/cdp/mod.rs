//! A small Chrome DevTools Protocol client for the pad's browser tests:
//! headless Debian `chromium` with `--remote-debugging-port=0`, one page
//! target in flat session mode over one websocket (tungstenite), commands
//! answered in order; events are skipped.
#![allow(dead_code)]

use serde_json::{Value, json};
use std::io::BufRead;
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The browser binary: `$S2S_CHROMIUM`, else `chromium` / `chromium-browser`
/// on the PATH. `None`, with the reason, where there is none.
pub fn find_browser() -> Result<PathBuf, String> {
    if let Ok(p) = std::env::var("S2S_CHROMIUM") {
        return Ok(PathBuf::from(p));
    }
    let path = std::env::var("PATH").unwrap_or_default();
    for name in ["chromium", "chromium-browser"] {
        for dir in path.split(':') {
            let p = Path::new(dir).join(name);
            if p.is_file() {
                return Ok(p);
            }
        }
    }
    Err("no chromium on the PATH (./dev setup installs Debian's `chromium` with apt-get where it runs as root)".into())
}

/// A running headless browser with one page attached.
pub struct Browser {
    child: Child,
    ws: tungstenite::WebSocket<TcpStream>,
    session: String,
    next_id: u64,
    _profile: PathBuf,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self._profile);
    }
}

impl Browser {
    /// Starts the browser (a `width`×`height` window) and opens a blank page.
    pub fn start(exe: &Path, profile: &Path, width: u32, height: u32) -> Self {
        std::fs::create_dir_all(profile).unwrap();
        let mut child = Command::new(exe)
            .args([
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--disable-background-networking",
                "--remote-debugging-port=0",
                "--remote-debugging-address=127.0.0.1",
                &format!("--window-size={width},{height}"),
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {}: {e}", exe.display()));
        // "DevTools listening on ws://127.0.0.1:PORT/devtools/browser/ID"
        let stderr = child.stderr.take().unwrap();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut sent = false;
            for line in std::io::BufReader::new(stderr)
                .lines()
                .map_while(Result::ok)
            {
                if !sent && let Some(i) = line.find("ws://") {
                    let _ = tx.send(line[i..].trim().to_string());
                    sent = true;
                }
            }
        });
        let url = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("chromium printed no DevTools address within 60 s");
        let hostport = url
            .trim_start_matches("ws://")
            .split('/')
            .next()
            .unwrap()
            .to_string();
        let stream = TcpStream::connect(&hostport).expect("connect to DevTools");
        stream
            .set_read_timeout(Some(Duration::from_secs(60)))
            .unwrap();
        let (ws, _) = tungstenite::client(url.as_str(), stream).expect("DevTools websocket");
        let mut b = Browser {
            child,
            ws,
            session: String::new(),
            next_id: 0,
            _profile: profile.to_path_buf(),
        };
        let t = b.call_browser("Target.createTarget", json!({ "url": "about:blank" }));
        let target = t["targetId"].as_str().unwrap().to_string();
        let s = b.call_browser(
            "Target.attachToTarget",
            json!({ "targetId": target, "flatten": true }),
        );
        b.session = s["sessionId"].as_str().unwrap().to_string();
        b.call("Page.enable", json!({}));
        b.call("Runtime.enable", json!({}));
        b.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": width, "height": height, "deviceScaleFactor": 1, "mobile": false }),
        );
        b
    }

    fn send(&mut self, method: &str, params: Value, session: bool) -> Value {
        self.next_id += 1;
        let id = self.next_id;
        let mut msg = json!({ "id": id, "method": method, "params": params });
        if session {
            msg["sessionId"] = json!(self.session);
        }
        self.ws
            .send(tungstenite::Message::Text(msg.to_string().into()))
            .expect("send to DevTools");
        loop {
            let m = self.ws.read().expect("read from DevTools");
            let tungstenite::Message::Text(t) = m else {
                continue;
            };
            let v: Value = serde_json::from_str(t.as_str()).expect("DevTools JSON");
            if v["id"].as_u64() == Some(id) {
                if let Some(e) = v.get("error") {
                    panic!("DevTools {method}: {e}");
                }
                return v["result"].clone();
            }
        }
    }

    /// A command to the browser itself.
    pub fn call_browser(&mut self, method: &str, params: Value) -> Value {
        self.send(method, params, false)
    }

    /// A command to the page.
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        self.send(method, params, true)
    }

    /// Evaluates a JS expression in the page (promises awaited); its JSON value.
    pub fn eval(&mut self, expr: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": expr, "awaitPromise": true, "returnByValue": true }),
        );
        if let Some(e) = r.get("exceptionDetails") {
            panic!("JS {expr}: {e}");
        }
        r["result"]["value"].clone()
    }

    /// Navigates and waits until `ready` (a JS expression) is true.
    pub fn goto(&mut self, url: &str, ready: &str) {
        self.call("Page.navigate", json!({ "url": url }));
        self.wait_for(ready, Duration::from_secs(60));
    }

    /// Waits until the JS expression is true (a watchdog against hangs,
    /// not a timing assertion). Panics with the expression after `limit`.
    pub fn wait_for(&mut self, expr: &str, limit: Duration) {
        let until = Instant::now() + limit;
        loop {
            if self.eval(&format!("!!({expr})")) == json!(true) {
                return;
            }
            assert!(Instant::now() < until, "waited {limit:?} for {expr}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Clicks the element with this id.
    pub fn click(&mut self, id: &str) {
        let ok = self.eval(&format!(
            "(() => {{ const b = document.getElementById('{id}'); if (!b || b.disabled) return false; b.click(); return true; }})()"
        ));
        assert_eq!(ok, json!(true), "#{id} is missing or disabled");
    }

    /// A mouse drag through `points` (CSS px): press, moves, release. Each
    /// event is acknowledged by the page before the next is sent.
    pub fn mouse_stroke(&mut self, points: &[[f64; 2]]) {
        let ev = |t: &str, p: [f64; 2], buttons: u32| json!({ "type": t, "x": p[0], "y": p[1], "button": "left", "buttons": buttons, "clickCount": 1, "pointerType": "mouse" });
        self.call("Input.dispatchMouseEvent", ev("mousePressed", points[0], 1));
        for p in &points[1..] {
            self.call("Input.dispatchMouseEvent", ev("mouseMoved", *p, 1));
        }
        self.call(
            "Input.dispatchMouseEvent",
            ev("mouseReleased", *points.last().unwrap(), 0),
        );
    }

    /// A one-finger touch drag through `points` (CSS px).
    pub fn touch_stroke(&mut self, points: &[[f64; 2]]) {
        self.call(
            "Emulation.setTouchEmulationEnabled",
            json!({ "enabled": true, "maxTouchPoints": 1 }),
        );
        let ev = |t: &str, p: Option<[f64; 2]>| {
            let tp: Vec<Value> = p
                .map(|p| vec![json!({ "x": p[0], "y": p[1], "id": 1 })])
                .unwrap_or_default();
            json!({ "type": t, "touchPoints": tp })
        };
        self.call(
            "Input.dispatchTouchEvent",
            ev("touchStart", Some(points[0])),
        );
        for p in &points[1..] {
            self.call("Input.dispatchTouchEvent", ev("touchMove", Some(*p)));
        }
        self.call("Input.dispatchTouchEvent", ev("touchEnd", None));
        self.call(
            "Emulation.setTouchEmulationEnabled",
            json!({ "enabled": false }),
        );
    }

    /// A PNG screenshot of the page.
    pub fn screenshot(&mut self) -> Vec<u8> {
        let r = self.call("Page.captureScreenshot", json!({ "format": "png" }));
        base64_decode(r["data"].as_str().unwrap())
    }
}

/// Standard base64 (the screenshot's encoding).
pub fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| -> Option<u32> {
        Some(match c {
            b'A'..=b'Z' => c - b'A',
            b'a'..=b'z' => c - b'a' + 26,
            b'0'..=b'9' => c - b'0' + 52,
            b'+' => 62,
            b'/' => 63,
            _ => return None,
        } as u32)
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut bits) = (0u32, 0);
    for c in s.bytes().filter_map(val) {
        acc = (acc << 6) | c;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((acc >> bits) as u8);
            acc &= (1 << bits) - 1;
        }
    }
    out
}

/// Starts `s2s-learner pad` with `args` and returns it with its URL (from
/// its ready line); its stderr goes to `log`.
pub fn spawn_pad(exe: &Path, args: &[&str], log: &Path) -> (s2s_tests::ChildGuard, String) {
    let mut cmd = Command::new(exe);
    cmd.arg("pad")
        .args(["--listen", "127.0.0.1:0"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log).unwrap());
    let mut g = s2s_tests::ChildGuard::spawn("s2s-learner pad", &mut cmd).expect("spawn pad");
    let mut out = std::io::BufReader::new(g.child.stdout.take().unwrap());
    let mut line = String::new();
    out.read_line(&mut line).expect("pad ready line");
    let url = line
        .trim()
        .strip_prefix("s2s-learner pad ready: ")
        .unwrap_or_else(|| {
            panic!(
                "no ready line from the pad: {line:?}; log: {}",
                std::fs::read_to_string(log).unwrap_or_default()
            )
        })
        .to_string();
    std::thread::spawn(move || {
        let mut l = String::new();
        while out.read_line(&mut l).map(|n| n > 0).unwrap_or(false) {
            l.clear();
        }
    });
    (g, url)
}

/// The client (CSS) position of image pixel `uv` in canvas `view{i}`, and
/// the page's inverse of it (what the page records for that position).
pub fn canvas_rect(b: &mut Browser, i: usize) -> [f64; 4] {
    let r = b.eval(&format!(
        "(() => {{ const c = document.getElementById('view{i}'); const r = c.getBoundingClientRect(); return [r.left, r.top, r.width / c.width, r.height / c.height]; }})()"
    ));
    let a = f64s(&r);
    [a[0], a[1], a[2], a[3]]
}

/// A JSON array of numbers (what a page's `eval` returned).
pub fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap_or_else(|| panic!("not an array: {v}"))
        .iter()
        .map(|x| x.as_f64().unwrap_or_else(|| panic!("not a number: {x}")))
        .collect()
}

/// A drawn stroke: the client positions to send (whole CSS px) and the image
/// points the page must record for them (`u = (x − left)·W/width − 0.5`).
pub fn stroke_for(rect: [f64; 4], image_pts: &[[f64; 2]]) -> (Vec<[f64; 2]>, Vec<[f64; 2]>) {
    let [left, top, sx, sy] = rect;
    let client: Vec<[f64; 2]> = image_pts
        .iter()
        .map(|p| {
            [
                (left + (p[0] + 0.5) * sx).round(),
                (top + (p[1] + 0.5) * sy).round(),
            ]
        })
        .collect();
    let image = client
        .iter()
        .map(|c| [(c[0] - left) / sx - 0.5, (c[1] - top) / sy - 0.5])
        .collect();
    (client, image)
}
