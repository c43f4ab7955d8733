//! The calibration written to calibration.json projects a known 3D point
//! onto the rendered image within a pixel (needs EGL: libegl1,
//! libegl-mesa0, libgl1-mesa-dri).

use s2s_hil_sim::camera::{self, Snapshotter};
use s2s_hil_sim::model::{MARKER_POS, Task};
use s2s_hil_sim::sim::{Sim, SimConfig};

/// Centroid of the red marker pixels.
fn find_red(rgb: &[u8], w: usize) -> Option<(f64, f64, usize)> {
    let (mut su, mut sv, mut n) = (0.0, 0.0, 0usize);
    for (i, px) in rgb.chunks_exact(3).enumerate() {
        let (r, g, b) = (px[0] as i32, px[1] as i32, px[2] as i32);
        if r > 120 && r > 3 * g && r > 3 * b {
            su += (i % w) as f64;
            sv += (i / w) as f64;
            n += 1;
        }
    }
    (n > 0).then(|| (su / n as f64, sv / n as f64, n))
}

#[test]
fn calibration_projects_the_marker_onto_the_rendered_images_within_a_pixel() {
    let sim = Sim::new(SimConfig {
        task: Task::Empty,
        marker: true,
        ..SimConfig::default()
    })
    .unwrap();
    let mut snap = Snapshotter::new(sim.model())
        .unwrap_or_else(|e| panic!("offscreen rendering (EGL) is needed for this test: {e}"));
    let cal = camera::calibration(&sim);
    assert_eq!(
        cal.cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>(),
        ["view0", "view1", "wrist"]
    );
    for cam in &cal.cameras {
        let [u, v] = cam.project(MARKER_POS).expect("in front of the camera");
        let rgb = snap.render(&sim, &cam.name).expect("renders");
        let (mu, mv, n) = find_red(&rgb, cam.width as usize).unwrap_or_else(|| {
            panic!(
                "{}: marker not visible (expected at {u:.1}, {v:.1})",
                cam.name
            )
        });
        let err = ((mu - u).powi(2) + (mv - v).powi(2)).sqrt();
        eprintln!(
            "{}: projected ({u:.2}, {v:.2}), found ({mu:.2}, {mv:.2}), {err:.3} px",
            cam.name
        );
        assert!(
            err < 1.0,
            "{}: projected ({u:.2}, {v:.2}), found ({mu:.2}, {mv:.2}) over {n} px: {err:.2} px",
            cam.name
        );
    }
}

#[test]
fn calibration_json_has_the_contract_fields() {
    let sim = Sim::new(SimConfig::default()).unwrap();
    let dir = std::env::temp_dir().join(format!("s2s-hil-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("calibration.json");
    camera::write_calibration(&sim, &p).unwrap();
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let list = v.as_array().expect("a JSON list");
    for c in list {
        for k in [
            "name",
            "width",
            "height",
            "fx",
            "fy",
            "cx",
            "cy",
            "dist",
            "T_base_from_cam",
        ] {
            assert!(c.get(k).is_some(), "missing {k}");
        }
        let t = c["T_base_from_cam"].as_array().unwrap();
        assert_eq!(t.len(), 4);
        assert_eq!(t[3], serde_json::json!([0.0, 0.0, 0.0, 1.0]));
    }
    // The reader's side: the learner reads calibration.json with this one
    // type (`s2s_learner::support::camera::Calibration` is `s2s_cell::Calibration`),
    // validated, equal to what the simulator computed, and the fingerprint
    // the shipped generator was trained for.
    let read = s2s_cell::Calibration::load(&p).expect("the learner reads what the simulator wrote");
    // Equal to what the simulator computed, up to the last digit JSON keeps.
    let want = camera::calibration(&sim);
    assert_eq!(read.cameras.len(), want.cameras.len());
    for (r, w) in read.cameras.iter().zip(&want.cameras) {
        assert_eq!((&r.name, r.width, r.height), (&w.name, w.width, w.height));
        let nums = |c: &s2s_cell::Camera| {
            let mut v = vec![c.fx, c.fy, c.cx, c.cy];
            v.extend(c.dist);
            v.extend(c.t_base_from_cam.iter().flatten());
            v.extend(c.t_flange_from_cam.iter().flatten().flatten());
            v
        };
        let (a, b) = (nums(r), nums(w));
        assert_eq!(a.len(), b.len(), "{}", r.name);
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-12, "{}: {x} vs {y}", r.name);
        }
    }
    assert_eq!(read.fingerprint(), want.fingerprint());
    assert_eq!(
        read.cameras
            .iter()
            .map(|c| c.name.as_str())
            .collect::<Vec<_>>(),
        ["view0", "view1", "wrist"]
    );
    assert!(read.cameras[2].t_flange_from_cam.is_some());
    let card = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../learner/models/sim-reach-v1/model.json");
    let card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&card).unwrap()).unwrap();
    assert_eq!(
        card["calibration"].as_str(),
        Some(read.fingerprint().as_str()),
        "the shipped generator is trained for these cameras"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
