//! One home: the controller's simulator config homes the arm exactly where
//! the simulator starts it, so the snapshot a person draws on shows the arm
//! where every demo starts.
use s2s_hil_sim::kin;
use s2s_hil_sim::sim::default_home;

fn sim_toml() -> toml::Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../controller/config/sim.toml");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    text.parse().unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn controller_sim_config_homes_where_the_simulator_starts() {
    let cfg = sim_toml();
    let robot = &cfg["robot"];
    let tcp_length = robot["tcp_length"].as_float().expect("tcp_length");
    let home_q: Vec<f64> = robot["home_q"]
        .as_array()
        .expect("home_q")
        .iter()
        .map(|v| v.as_float().expect("a number"))
        .collect();
    let sim_home = default_home(tcp_length);
    let max_dq = home_q
        .iter()
        .zip(sim_home)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(
        max_dq < 1e-4,
        "controller/config/sim.toml home_q {home_q:?} differs from the simulator's default_home {sim_home:?}"
    );
    let q: [f64; 6] = home_q.try_into().unwrap();
    let p = kin::fk_tcp(&q, tcp_length).translation.vector;
    let want = [-0.30, -0.10, 0.25];
    for k in 0..3 {
        assert!(
            (p[k] - want[k]).abs() < 1e-3,
            "home TCP {p:?}, want {want:?}"
        );
    }
}
