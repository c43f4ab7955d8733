//! The steady-state 2 ms cycle (program emulation, IK, physics, safety,
//! snapshot) does not allocate.

use s2s_hil_sim::kin;
use s2s_hil_sim::model::Task;
use s2s_hil_sim::program::{ServoProgram, reg};
use s2s_hil_sim::sim::{Sim, SimConfig};
use s2s_hil_sim::state::Registers;
use s2s_test_support::alloc::{self, CountingAlloc};

#[global_allocator]
static A: CountingAlloc = CountingAlloc;

#[test]
fn the_servo_cycle_does_not_allocate() {
    let mut sim = Sim::new(SimConfig {
        task: Task::PickPlace,
        ..SimConfig::default()
    })
    .unwrap();
    let mut regs = Registers::default();
    let pose = kin::to_ur_pose(&sim.tcp_pose());
    regs.double[reg::IN_TARGET..reg::IN_TARGET + 6].copy_from_slice(&pose);
    regs.double[reg::IN_TRACK_MAX] = 0.02;
    sim.set_inputs(&regs);
    sim.start_program(ServoProgram::parse(s2s_rtde::servo_contract::SCRIPT).unwrap())
        .unwrap();
    regs.int[reg::IN_MODE] = 1;
    regs.int[reg::IN_SEQ] = 1;
    let run = |sim: &mut Sim, regs: &mut Registers, n: usize| {
        for k in 0..n {
            regs.int[reg::IN_HEARTBEAT] += 1;
            // Inside the reachable workspace: x −0.32 … −0.24, z 0.20 … 0.25.
            let a = k as f64 * 0.004;
            regs.double[reg::IN_TARGET] = pose[0] + 0.02 + 0.04 * a.sin();
            regs.double[reg::IN_TARGET + 2] = pose[2] - 0.025 * (1.0 - a.cos());
            sim.set_inputs(regs);
            sim.step();
            std::hint::black_box(sim.state(0.0));
        }
    };
    run(&mut sim, &mut regs, 200);
    // Counted on this thread only (the harness's threads may allocate).
    alloc::set_role(1);
    let before = alloc::role_count(1);
    run(&mut sim, &mut regs, 2000);
    let after = alloc::role_count(1);
    alloc::set_role(alloc::NO_ROLE);
    assert_eq!(
        sim.safety_mode(),
        s2s_hil_sim::state::SafetyMode::Normal,
        "{:?}",
        sim.events
    );
    assert_eq!(after - before, 0, "allocations in 2000 cycles");
}
