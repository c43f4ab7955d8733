//! Task scenes: seeded randomisation on reset and the success detectors.
//!
//! - `button-press`: the button is placed uniformly at random in a
//!   trapezoid 20 cm deep (x from −0.20 to −0.40 m, away from the base)
//!   whose width grows from 20 cm (near edge) to 25 cm (far edge), centred at
//!   y = −0.10 m. Success: the cap is pressed deeper than 6 mm.
//! - `toast-press`: the toaster is jittered ±3 cm, three clutter objects are
//!   scattered in the trapezoid away from it. Success: lever travel > 30 mm.
//! - `pick-place`: toaster and plate jittered, the bread stands in the slot.
//!   Success: the bread rests on the plate (centre within the plate, low,
//!   slow) and no finger touches it.

use crate::model::{self, SimCreateError, Task, WORKSPACE_CENTRE};
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::sync::Arc;

/// Trapezoid: near edge (x = −0.20 m) 20 cm wide, far edge (x = −0.40 m) 25 cm.
pub fn sample_trapezoid(rng: &mut ChaCha8Rng) -> [f64; 2] {
    loop {
        let u: f64 = rng.random_range(0.0..1.0);
        let v: f64 = rng.random_range(-0.125..0.125);
        let half_width = (0.20 + 0.05 * u) / 2.0;
        if v.abs() <= half_width {
            return [
                WORKSPACE_CENTRE[0] + 0.10 - 0.20 * u,
                WORKSPACE_CENTRE[1] + v,
            ];
        }
    }
}

/// The task objects of one scene.
#[derive(Debug, Clone)]
pub struct Scene {
    task: Task,
    rng: ChaCha8Rng,
    next_seed: u64,
    seed: u64,
    /// mocap index of the button / toaster.
    main_mocap: Option<usize>,
    /// mocap index of the plate.
    plate_mocap: Option<usize>,
    /// qpos/qvel address of the button or lever slide.
    slide: Option<(usize, usize)>,
    /// qpos/qvel addresses of free bodies (bread or clutter).
    free: Vec<(usize, usize)>,
    bread_body: Option<usize>,
    pad_geoms: [usize; 2],
    /// Object positions after the last reset (x, y) for logs/tests.
    pub main_xy: [f64; 2],
    /// Plate position after the last reset.
    pub plate_xy: [f64; 2],
}

fn mocap_of(model: &MjModel, body: &str) -> Option<usize> {
    let b = model.name_to_id(MjtObjBase::mjOBJ_BODY, body)?;
    let m = model.body_mocapid()[b];
    (m >= 0).then_some(m as usize)
}

fn joint_of(model: &MjModel, joint: &str) -> Option<(usize, usize)> {
    let j = model.name_to_id(MjtObjBase::mjOBJ_JOINT, joint)?;
    Some((
        model.jnt_qposadr()[j] as usize,
        model.jnt_dofadr()[j] as usize,
    ))
}

impl Scene {
    /// Finds the task's objects in the model.
    pub fn new(model: &MjModel, task: Task, seed: u64) -> Result<Self, SimCreateError> {
        let main_mocap = match task {
            Task::ButtonPress => {
                Some(mocap_of(model, "button_base").ok_or(SimCreateError::Missing("button"))?)
            }
            Task::ToastPress | Task::PickPlace => {
                Some(mocap_of(model, "toaster").ok_or(SimCreateError::Missing("toaster"))?)
            }
            Task::Empty => None,
        };
        let plate_mocap = mocap_of(model, "plate");
        let slide = joint_of(model, "button").or_else(|| joint_of(model, "lever"));
        let mut free = Vec::new();
        for i in 0..model::CLUTTER {
            if let Some(j) = joint_of(model, &format!("clutter{i}")) {
                free.push(j);
            }
        }
        if let Some(j) = joint_of(model, "bread") {
            free.push(j);
        }
        let pad = |n| {
            model
                .name_to_id(MjtObjBase::mjOBJ_GEOM, n)
                .ok_or(SimCreateError::Missing("finger pads"))
        };
        Ok(Self {
            task,
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_seed: seed,
            seed,
            main_mocap,
            plate_mocap,
            slide,
            free,
            bread_body: model.name_to_id(MjtObjBase::mjOBJ_BODY, "bread"),
            pad_geoms: [pad("pad_r")?, pad("pad_l")?],
            main_xy: WORKSPACE_CENTRE,
            plate_xy: [0.0; 2],
        })
    }

    /// The task.
    pub fn task(&self) -> Task {
        self.task
    }

    /// Seed of the last reset.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Re-places the objects. `None` takes the next seed of the sequence.
    pub fn reset(&mut self, data: &mut MjData<Arc<MjModel>>, seed: Option<u64>) -> u64 {
        let seed = seed.unwrap_or(self.next_seed);
        self.next_seed = seed.wrapping_add(1);
        self.seed = seed;
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let rng = &mut self.rng;
        let jitter = |r: &mut ChaCha8Rng, c: [f64; 2], d: f64| {
            [c[0] + r.random_range(-d..=d), c[1] + r.random_range(-d..=d)]
        };
        let mut placed: Vec<([f64; 2], f64)> = Vec::new();
        match self.task {
            Task::Empty => {}
            Task::ButtonPress => {
                self.main_xy = sample_trapezoid(rng);
            }
            Task::ToastPress => {
                self.main_xy = jitter(rng, [-0.33, -0.12], 0.03);
                placed.push((self.main_xy, 0.13));
            }
            Task::PickPlace => {
                self.main_xy = jitter(rng, [-0.32, -0.20], 0.02);
                self.plate_xy = jitter(rng, [-0.30, 0.06], 0.03);
            }
        }
        if let Some(m) = self.main_mocap {
            data.mocap_pos_mut()[m] = [self.main_xy[0], self.main_xy[1], 0.0];
        }
        if let Some(m) = self.plate_mocap {
            data.mocap_pos_mut()[m] = [self.plate_xy[0], self.plate_xy[1], 0.0];
        }
        if let Some((q, d)) = self.slide {
            data.qpos_mut()[q] = 0.0;
            data.qvel_mut()[d] = 0.0;
        }
        let heights = [0.0505, 0.0405, 0.0405];
        for (i, &(q, d)) in self.free.iter().enumerate() {
            let (xy, z, yaw) = if self.task == Task::PickPlace {
                (self.main_xy, 0.111, 0.0)
            } else {
                // Clutter: rejection-sample away from the toaster and each other.
                let mut xy = sample_trapezoid(rng);
                for _ in 0..200 {
                    if placed.iter().all(|(p, r)| {
                        ((p[0] - xy[0]).powi(2) + (p[1] - xy[1]).powi(2)).sqrt() > r + 0.05
                    }) {
                        break;
                    }
                    xy = [
                        rng.random_range(-0.45..-0.15),
                        rng.random_range(-0.30..0.15),
                    ];
                }
                placed.push((xy, 0.05));
                (
                    xy,
                    heights[i % 3],
                    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI),
                )
            };
            let qpos = data.qpos_mut();
            qpos[q] = xy[0];
            qpos[q + 1] = xy[1];
            qpos[q + 2] = z;
            let h: f64 = yaw / 2.0;
            qpos[q + 3] = h.cos();
            qpos[q + 4] = 0.0;
            qpos[q + 5] = 0.0;
            qpos[q + 6] = h.sin();
            for v in &mut data.qvel_mut()[d..d + 6] {
                *v = 0.0;
            }
        }
        seed
    }

    /// Depth of the button / lever (m, positive = pressed).
    pub fn press_depth(&self, data: &MjData<Arc<MjModel>>) -> f64 {
        self.slide.map(|(q, _)| -data.qpos()[q]).unwrap_or(0.0)
    }

    /// The task's success condition in the current state.
    pub fn success(&self, data: &MjData<Arc<MjModel>>, _robot: (usize, usize)) -> bool {
        match self.task {
            Task::Empty => false,
            Task::ButtonPress => self.press_depth(data) > model::BUTTON_SUCCESS_DEPTH,
            Task::ToastPress => self.press_depth(data) > model::LEVER_SUCCESS_TRAVEL,
            Task::PickPlace => {
                let (Some(b), Some(&(_, d))) = (self.bread_body, self.free.last()) else {
                    return false;
                };
                let p = data.xpos()[b];
                let v = &data.qvel()[d..d + 3];
                let speed = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
                let r =
                    ((p[0] - self.plate_xy[0]).powi(2) + (p[1] - self.plate_xy[1]).powi(2)).sqrt();
                let touched = data.contact().iter().any(|c| {
                    let g = [c.geom1 as usize, c.geom2 as usize];
                    let model = data.model();
                    let bodies = [
                        model.geom_bodyid()[g[0]] as usize,
                        model.geom_bodyid()[g[1]] as usize,
                    ];
                    bodies.contains(&b)
                        && (self.pad_geoms.contains(&g[0]) || self.pad_geoms.contains(&g[1]))
                });
                r < model::PLATE_RADIUS - 0.02 && p[2] < 0.075 && speed < 0.05 && !touched
            }
        }
    }
}
