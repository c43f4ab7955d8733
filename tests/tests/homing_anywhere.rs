//! Homing from anywhere (issue 28): the real simulator (`--lockstep`,
//! button-press) and the real controller with `controller/config/sim.toml`
//! (the main job's limits). For 24 seeded points spread over box ∩ floor ∩
//! reach — the region the filter lets targets into — a scripted learner
//! drives the arm there at full step speed and asks for a new episode: every
//! reset must end in a new running episode, the arm at home, with no fault
//! (no `HOME_UNSAFE`, no `RESET_TIMEOUT`, no pose-limit fault) and no
//! protective stop. The bounds on ticks are hang watchdogs, not timing
//! assertions. Build the binaries first: `cargo build --workspace --bins`.

use s2s_controller::config::Config;
use s2s_controller::filter::TARGET_INSET;
use s2s_shm::ControllerState;
use s2s_tests::{ScriptedLearner, Sim, test_dir, unique_namespace};

/// SplitMix64: the test's own repeatable points.
fn splitmix(state: &mut u64) -> f64 {
    *state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
}

#[test]
fn homing_from_anywhere_inside_the_region_starts_a_new_episode() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let config = std::fs::read_to_string(root.join("controller/config/sim.toml")).unwrap();
    let cfg = Config::from_toml(&config).unwrap();
    let region = cfg.region();
    let inner = region.inset(TARGET_INSET);
    let home = s2s_controller::kin::tcp_xyz(&cfg.robot.home_q, cfg.robot.tcp_length);

    let dir = test_dir("homing-anywhere");
    let ns = unique_namespace("homing-anywhere");
    let sim = Sim::spawn(&dir, &["--lockstep"]);
    let mut controller = sim.spawn_controller(&dir, &config, &ns);
    let log = || std::fs::read_to_string(dir.join("controller.log")).unwrap_or_default();
    let mut l = ScriptedLearner::open(&ns);
    let mut o = l.reset(600).expect("the first episode");

    let mut rng = 28u64;
    let (mut trials, mut failures) = (0, Vec::new());
    while trials < 24 {
        let p = [
            region.lo[0] + splitmix(&mut rng) * (region.hi[0] - region.lo[0]),
            region.lo[1] + splitmix(&mut rng) * (region.hi[1] - region.lo[1]),
            region.lo[2] + splitmix(&mut rng) * (region.hi[2] - region.lo[2]),
        ];
        if !inner.contains(p, 0.0) {
            continue;
        }
        trials += 1;
        // There at full speed (objects of the scene may stop it short).
        o = l.go_to(o, p, 0.01, 80);
        let reached = [o.tcp_pose[0], o.tcp_pose[1], o.tcp_pose[2]];
        assert!(controller.is_running(), "controller exited:\n{}", log());
        match l.reset(450) {
            Some(n) => {
                let d = (0..3)
                    .map(|i| (n.tcp_pose[i] - home[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                if d > 0.01 {
                    failures.push(format!(
                        "from {reached:.3?}: the new episode began {:.1} mm from home",
                        d * 1e3
                    ));
                }
                o = n;
            }
            None => {
                let n = l.next_obs();
                failures.push(format!(
                    "from {reached:.3?} (asked {p:.3?}): no new episode; state {:?}, faults {:?}",
                    ControllerState::from_u8(n.state),
                    l.records.last().map(|r| r.limits())
                ));
                // Recover for the next trial as a learner may (sim.toml
                // allows it), so one failure does not hide the others.
                o = l
                    .reset(900)
                    .unwrap_or_else(|| panic!("could not recover after {failures:?}:\n{}", log()));
            }
        }
        l.records.clear();
    }
    assert!(
        failures.is_empty(),
        "{} of {trials} homings failed:\n{}\ncontroller log:\n{}",
        failures.len(),
        failures.join("\n"),
        log()
    );
}
