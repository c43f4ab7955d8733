//! The hand-written MJCF of the UR3e, a Hand-E-like gripper, the table, the
//! task scenes and the cameras.
//!
//! # How the arm is built
//! Body `i` (`link1` … `link6`) carries joint `i` about its local z axis at
//! its origin; its frame is DH frame `i-1` rotated by `q_i`. The next body
//! sits at `(a_i, 0, d_i)` with orientation `Rx(alpha_i)`, so MuJoCo's chain
//! is exactly `Rz(q) Tz(d) Tx(a) Rx(alpha)` per joint: world = DH base frame
//! and joint zero = the real robot's zero. The `flange` site is DH frame 6.
//!
//! # Masses and inertias
//! Masses are UR's published values (`shared/docs/ur3e.md`). Inertias are
//! estimated: each link is a uniform solid cylinder of its housing radius `r`
//! and length `L` along the link's main axis, centre of mass at the middle of
//! the link segment (offset along the joint axis by UR's published shoulder
//! and elbow offsets), `I_axial = m r²/2`, `I_transverse = m (3r² + L²)/12`.
//! Reflected motor inertia is modelled as joint `armature`.
//!
//! # Control
//! Joint actuators are position servos (`kp`, `kv`) whose gravity
//! compensation goes through the actuator (`actuatorgravcomp`), so the total
//! joint torque — servo plus gravity feed-forward — is clipped at UR's joint
//! torque limits, as on the real controller.

use crate::kin::{DH_A, DH_ALPHA, DH_D, Q_LIMIT, TAU_LIMIT};
use std::fmt::Write as _;

/// Why a simulation could not be created.
#[derive(Debug, thiserror::Error)]
pub enum SimCreateError {
    /// MuJoCo refused the generated MJCF.
    #[error("MuJoCo could not load the model: {0}")]
    Model(String),
    /// A named element is missing from the model.
    #[error("the model has no {0}")]
    Missing(&'static str),
}

/// Gripper stroke (m): fully open distance between the finger pads.
pub const GRIPPER_STROKE: f64 = 0.05;
/// Default TCP offset along the flange z axis (m), Hand-E.
pub const DEFAULT_TCP_LENGTH: f64 = 0.15;
/// Square image size of the cameras (px).
pub const IMAGE_SIZE: usize = 480;
/// Vertical field of view of the fixed cameras (degrees). 30° frames the
/// task region (x −0.42…−0.18, y −0.26…0.10, z 0…0.28 m, home included) so
/// that a 64-px sketch pixel spans ≈ 7.6 mm at its centre (55° gave
/// 14–16 mm; learner/BENCHMARKS.md §10 measures what that costs the
/// generator).
pub const FIXED_FOVY_DEG: f64 = 30.0;
/// Vertical field of view of the wrist camera (degrees).
pub const WRIST_FOVY_DEG: f64 = 75.0;

/// Servo stiffness per joint (N·m/rad).
pub const KP: [f64; 6] = [1500.0, 1500.0, 900.0, 250.0, 250.0, 250.0];
/// Servo damping per joint (N·m·s/rad).
pub const KV: [f64; 6] = [60.0, 60.0, 35.0, 8.0, 8.0, 8.0];
/// Reflected motor inertia per joint (kg·m²).
pub const ARMATURE: [f64; 6] = [0.12, 0.12, 0.08, 0.04, 0.04, 0.04];

/// Published link masses (kg): base, shoulder, upper arm, forearm, wrist 1–3.
pub const LINK_MASS: [f64; 7] = [2.0, 1.98, 3.4445, 1.437, 0.871, 0.805, 0.261];
/// Hand-E body and finger masses (kg).
pub const GRIPPER_MASS: f64 = 0.86;
/// Mass of one finger (kg).
pub const FINGER_MASS: f64 = 0.04;

/// Which task scene the table carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// Only the table.
    Empty,
    /// A spring-loaded button.
    ButtonPress,
    /// A toaster lever to push down, with clutter.
    ToastPress,
    /// A slice of bread to move from the toaster onto a plate.
    PickPlace,
}

/// Centre of the task trapezoid (base frame, m).
pub const WORKSPACE_CENTRE: [f64; 2] = [-0.30, -0.10];

/// A fixed camera looking from `pos` at `target`.
#[derive(Debug, Clone, Copy)]
pub struct FixedCamera {
    /// Name in the MJCF and in calibration.json.
    pub name: &'static str,
    /// Position (m, base frame).
    pub pos: [f64; 3],
    /// Point it looks at (m, base frame).
    pub target: [f64; 3],
}

/// Point the two sketch views look at: the centre of the task region.
pub const VIEW_TARGET: [f64; 3] = [-0.30, -0.08, 0.14];

/// The two sketch views, roughly orthogonal, looking at the task region from
/// ≈ 0.9 m (from −y and from −x, ≈ 35° above the table).
pub const FIXED_CAMERAS: [FixedCamera; 2] = [
    FixedCamera {
        name: "view0",
        pos: [-0.30, -0.83, 0.66],
        target: VIEW_TARGET,
    },
    FixedCamera {
        name: "view1",
        pos: [-1.05, -0.03, 0.66],
        target: VIEW_TARGET,
    },
];

/// Wrist camera position in the gripper frame (= flange frame), m.
pub const WRIST_CAMERA_POS: [f64; 3] = [0.0, -0.055, 0.06];

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    [a[0] / n, a[1] / n, a[2] / n]
}

/// MuJoCo camera axes (x right, y up; it looks along −z) for a look-at.
pub fn look_at_axes(pos: [f64; 3], target: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let f = normalise([target[0] - pos[0], target[1] - pos[1], target[2] - pos[2]]);
    let x = normalise(cross(f, [0.0, 0.0, 1.0]));
    let z = [-f[0], -f[1], -f[2]];
    let y = cross(z, x);
    (x, y)
}

/// Inertia of a solid cylinder along `axis` (0 x, 1 y, 2 z).
fn cylinder_inertia(m: f64, r: f64, l: f64, axis: usize) -> [f64; 3] {
    let ax = m * r * r / 2.0;
    let tr = m * (3.0 * r * r + l * l) / 12.0;
    let mut out = [tr; 3];
    out[axis] = ax;
    out
}

struct Link {
    com: [f64; 3],
    r: f64,
    l: f64,
    axis: usize,
    geoms: &'static str,
}

/// Per-link geometry in the link's body frame (see the module doc).
fn links() -> [Link; 6] {
    [
        Link {
            com: [0.0, 0.0, 0.12],
            r: 0.045,
            l: 0.11,
            axis: 2,
            geoms: r#"<geom class="arm" type="capsule" fromto="0 0 0.10 0 0 0.16" size="0.045"/>"#,
        },
        Link {
            com: [DH_A[1] / 2.0, 0.0, 0.12],
            r: 0.04,
            l: 0.244,
            axis: 0,
            geoms: r#"<geom class="arm" type="capsule" fromto="0 0 0.12 -0.24355 0 0.12" size="0.04"/>
<geom class="arm" type="cylinder" fromto="0 0 0.03 0 0 0.16" size="0.045"/>"#,
        },
        Link {
            com: [DH_A[2] / 2.0, 0.0, 0.093],
            r: 0.035,
            l: 0.213,
            axis: 0,
            geoms: r#"<geom class="arm" type="capsule" fromto="0 0 0.093 -0.2132 0 0.093" size="0.035"/>
<geom class="arm" type="cylinder" fromto="0 0 0.06 0 0 0.13" size="0.038"/>"#,
        },
        Link {
            com: [0.0, 0.0, 0.115],
            r: 0.032,
            l: 0.09,
            axis: 2,
            geoms: r#"<geom class="arm" type="cylinder" fromto="0 0 0.075 0 0 0.16" size="0.032"/>"#,
        },
        Link {
            com: [0.0, 0.0, 0.07],
            r: 0.032,
            l: 0.09,
            axis: 2,
            geoms: r#"<geom class="arm" type="cylinder" fromto="0 0 0.04 0 0 0.115" size="0.032"/>"#,
        },
        Link {
            com: [0.0, 0.0, 0.075],
            r: 0.032,
            l: 0.04,
            axis: 2,
            geoms: r#"<geom class="arm" type="cylinder" fromto="0 0 0.055 0 0 0.0921" size="0.032"/>"#,
        },
    ]
}

const JOINT_NAMES: [&str; 6] = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
];

/// Names of the arm joints, in order.
pub fn joint_names() -> [&'static str; 6] {
    JOINT_NAMES
}

fn quat_rx(alpha: f64) -> [f64; 4] {
    [(alpha / 2.0).cos(), (alpha / 2.0).sin(), 0.0, 0.0]
}

fn arm_xml(out: &mut String) {
    let links = links();
    for i in 0..6 {
        let (pos, quat) = if i == 0 {
            ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
        } else {
            ([DH_A[i - 1], 0.0, DH_D[i - 1]], quat_rx(DH_ALPHA[i - 1]))
        };
        let l = &links[i];
        let inertia = cylinder_inertia(LINK_MASS[i + 1], l.r, l.l, l.axis);
        let _ = writeln!(
            out,
            r#"<body name="link{n}" pos="{:.17} {:.17} {:.17}" quat="{:.17} {:.17} {:.17} {:.17}" gravcomp="1">
<inertial pos="{:.6} {:.6} {:.6}" mass="{}" diaginertia="{:.8} {:.8} {:.8}"/>
<joint name="{}" axis="0 0 1" range="{:.10} {:.10}" armature="{}" damping="0.5" actuatorgravcomp="true" actuatorfrcrange="{} {}"/>
{}"#,
            pos[0],
            pos[1],
            pos[2],
            quat[0],
            quat[1],
            quat[2],
            quat[3],
            l.com[0],
            l.com[1],
            l.com[2],
            LINK_MASS[i + 1],
            inertia[0],
            inertia[1],
            inertia[2],
            JOINT_NAMES[i],
            -Q_LIMIT[i],
            Q_LIMIT[i],
            ARMATURE[i],
            -TAU_LIMIT[i],
            TAU_LIMIT[i],
            l.geoms,
            n = i + 1,
        );
    }
    // Flange (DH frame 6) and the gripper, welded to it.
    let _ = writeln!(
        out,
        r#"<site name="flange" pos="0 0 {d6:.17}" size="0.005" rgba="0 0 1 1"/>
<body name="gripper" pos="0 0 {d6:.17}" gravcomp="1">
<inertial pos="0 0 0.05" mass="{GRIPPER_MASS}" diaginertia="0.0012 0.0012 0.0006"/>
<geom class="arm" type="cylinder" fromto="0 0 0 0 0 0.02" size="0.037" rgba="0.15 0.15 0.15 1"/>
<geom class="arm" type="box" pos="0 0 0.0625" size="0.045 0.028 0.0425" rgba="0.15 0.15 0.15 1"/>
<camera name="wrist" pos="{wx} {wy} {wz}" xyaxes="1 0 0 0 -1 0" fovy="{WRIST_FOVY_DEG}"/>
<body name="finger_r" pos="0 0 0.1325" gravcomp="1">
<inertial pos="0 0 0" mass="{FINGER_MASS}" diaginertia="1e-5 1e-5 1e-5"/>
<joint name="finger_r" type="slide" axis="1 0 0" range="0 0.025" damping="2" armature="0.01"/>
<geom name="pad_r" class="finger" type="box" pos="0.005 0 0" size="0.005 0.011 0.0275"/>
</body>
<body name="finger_l" pos="0 0 0.1325" gravcomp="1">
<inertial pos="0 0 0" mass="{FINGER_MASS}" diaginertia="1e-5 1e-5 1e-5"/>
<joint name="finger_l" type="slide" axis="-1 0 0" range="0 0.025" damping="2" armature="0.01"/>
<geom name="pad_l" class="finger" type="box" pos="-0.005 0 0" size="0.005 0.011 0.0275"/>
</body>
</body>"#,
        d6 = DH_D[5],
        wx = WRIST_CAMERA_POS[0],
        wy = WRIST_CAMERA_POS[1],
        wz = WRIST_CAMERA_POS[2],
    );
    for _ in 0..6 {
        out.push_str("</body>\n");
    }
}

/// Spring-loaded button: preload 4 N, 8 N at the 8 mm end stop.
pub const BUTTON_TRAVEL: f64 = 0.008;
/// Button spring stiffness (N/m).
pub const BUTTON_STIFFNESS: f64 = 500.0;
/// Depth past which the button counts as pressed (m).
pub const BUTTON_SUCCESS_DEPTH: f64 = 0.006;
/// Toaster lever travel (m).
pub const LEVER_TRAVEL: f64 = 0.04;
/// Lever travel past which the toast counts as pressed (m).
pub const LEVER_SUCCESS_TRAVEL: f64 = 0.03;
/// Plate radius (m).
pub const PLATE_RADIUS: f64 = 0.09;
/// Number of clutter objects in toast-press.
pub const CLUTTER: usize = 3;

fn toaster_xml(out: &mut String, with_lever: bool) {
    // Toaster: mocap body (moved on reset), a box with a slot along y.
    // Outer 0.12 (x) × 0.20 (y) × 0.12 (z); the slot is 0.03 × 0.13, floor at 0.06.
    out.push_str(
        r#"<body name="toaster" mocap="true" pos="-0.30 -0.10 0">
<geom class="scene" type="box" pos="-0.0375 0 0.06" size="0.0225 0.1 0.06" rgba="0.75 0.75 0.78 1"/>
<geom class="scene" type="box" pos="0.0375 0 0.06" size="0.0225 0.1 0.06" rgba="0.75 0.75 0.78 1"/>
<geom class="scene" type="box" pos="0 0.0825 0.06" size="0.015 0.0175 0.06" rgba="0.75 0.75 0.78 1"/>
<geom class="scene" type="box" pos="0 -0.0825 0.06" size="0.015 0.0175 0.06" rgba="0.75 0.75 0.78 1"/>
<geom class="scene" type="box" pos="0 0 0.03" size="0.015 0.065 0.03" rgba="0.3 0.3 0.3 1"/>
"#,
    );
    if with_lever {
        let _ = writeln!(
            out,
            r#"<body name="lever" pos="0.075 0 0.10">
<inertial pos="0 0 0" mass="0.02" diaginertia="1e-6 1e-6 1e-6"/>
<joint name="lever" type="slide" axis="0 0 1" range="-{LEVER_TRAVEL} 0" stiffness="150" springref="0.03" damping="3"/>
<geom class="scene" type="box" pos="0.01 0 0" size="0.02 0.025 0.008" rgba="0.1 0.1 0.1 1"/>
</body>"#
        );
    }
    out.push_str("</body>\n");
}

fn scene_xml(out: &mut String, task: Task) {
    match task {
        Task::Empty => {}
        Task::ButtonPress => {
            let _ = writeln!(
                out,
                r#"<body name="button_base" mocap="true" pos="-0.30 -0.10 0">
<geom class="scene" type="cylinder" pos="0 0 0.01" size="0.04 0.01" rgba="0.2 0.2 0.2 1"/>
<body name="button_cap" pos="0 0 0.02">
<inertial pos="0 0 0" mass="0.01" diaginertia="1e-6 1e-6 1e-6"/>
<joint name="button" type="slide" axis="0 0 1" range="-{BUTTON_TRAVEL} 0" stiffness="{BUTTON_STIFFNESS}" springref="0.008" damping="2"/>
<geom name="button_cap" class="scene" type="cylinder" pos="0 0 0" size="0.03 0.01" rgba="0.85 0.1 0.1 1"/>
</body>
</body>"#
            );
        }
        Task::ToastPress => {
            toaster_xml(out, true);
            for i in 0..CLUTTER {
                let (shape, rgba) = match i % 3 {
                    0 => (r#"type="cylinder" size="0.035 0.05""#, "0.2 0.4 0.8 1"),
                    1 => (r#"type="box" size="0.03 0.04 0.04""#, "0.9 0.7 0.2 1"),
                    _ => (r#"type="cylinder" size="0.025 0.04""#, "0.3 0.7 0.3 1"),
                };
                let _ = writeln!(
                    out,
                    r#"<body name="clutter{i}" pos="-0.1 {y} 0.06">
<freejoint name="clutter{i}"/>
<geom class="scene" {shape} mass="0.15" rgba="{rgba}"/>
</body>"#,
                    y = 0.2 + 0.1 * i as f64
                );
            }
        }
        Task::PickPlace => {
            toaster_xml(out, false);
            out.push_str(
                r#"<body name="plate" mocap="true" pos="-0.30 0.05 0">
<geom name="plate" class="scene" type="cylinder" pos="0 0 0.005" size="0.09 0.005" rgba="0.95 0.95 0.95 1"/>
</body>
<body name="bread" pos="-0.30 -0.10 0.111">
<freejoint name="bread"/>
<geom name="bread" class="scene" type="box" size="0.006 0.05 0.05" mass="0.03" friction="1.2 0.01 0.001" rgba="0.85 0.65 0.35 1"/>
</body>
"#,
            );
        }
    }
}

/// Position of the calibration marker site (m, base frame); drawn only
/// when `marker` is set in [`mjcf_with`].
pub const MARKER_POS: [f64; 3] = [-0.23, -0.03, 0.05];

/// The complete MJCF of the arm, gripper, table, task scene and cameras.
pub fn mjcf(task: Task) -> String {
    mjcf_with(task, false)
}

/// [`mjcf`], optionally with a visible red calibration marker at
/// [`MARKER_POS`].
pub fn mjcf_with(task: Task, marker: bool) -> String {
    let mut out = String::with_capacity(16 * 1024);
    let _ = write!(
        out,
        r#"<mujoco model="s2s-ur3e-{task:?}">
<compiler angle="radian" autolimits="true"/>
<option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10" gravity="0 0 -9.81"/>
<visual><global offwidth="{IMAGE_SIZE}" offheight="{IMAGE_SIZE}"/><quality shadowsize="2048"/></visual>
<asset><material name="marker" rgba="1 0 0 1" emission="1" specular="0" shininess="0"/></asset>
<default>
<default class="arm"><geom contype="2" conaffinity="1" rgba="0.55 0.6 0.65 1" friction="0.8 0.01 0.001"/></default>
<default class="finger"><geom contype="2" conaffinity="1" rgba="0.1 0.1 0.1 1" friction="1.5 0.01 0.001" condim="4"/></default>
<default class="scene"><geom contype="1" conaffinity="3" friction="0.8 0.01 0.001"/></default>
</default>
<worldbody>
<light name="top" pos="-0.3 -0.1 1.5" dir="0 0 -1" diffuse="0.8 0.8 0.8" directional="false"/>
<light name="side" pos="-1.0 -1.0 1.0" dir="0.6 0.6 -0.6" diffuse="0.3 0.3 0.3"/>
<geom name="floor" type="plane" pos="0 0 -0.75" size="3 3 0.1" rgba="0.35 0.35 0.38 1" contype="1" conaffinity="3"/>
<geom name="table" class="scene" type="box" pos="-0.25 0 -0.02" size="0.55 0.6 0.02" rgba="0.55 0.42 0.3 1"/>
<geom name="base" type="cylinder" pos="0 0 0.045" size="0.064 0.045" rgba="0.55 0.6 0.65 1" contype="0" conaffinity="0" mass="{base_mass}"/>
<site name="marker" pos="{mx} {my} {mz}" size="0.006" material="marker" rgba="1 0 0 {alpha}"/>
"#,
        base_mass = LINK_MASS[0],
        mx = MARKER_POS[0],
        my = MARKER_POS[1],
        mz = MARKER_POS[2],
        alpha = if marker { 1 } else { 0 },
    );
    for cam in FIXED_CAMERAS {
        let (x, y) = look_at_axes(cam.pos, cam.target);
        let _ = writeln!(
            out,
            r#"<camera name="{}" pos="{} {} {}" xyaxes="{:.12} {:.12} {:.12} {:.12} {:.12} {:.12}" fovy="{FIXED_FOVY_DEG}"/>"#,
            cam.name, cam.pos[0], cam.pos[1], cam.pos[2], x[0], x[1], x[2], y[0], y[1], y[2]
        );
    }
    arm_xml(&mut out);
    scene_xml(&mut out, task);
    out.push_str("</worldbody>\n<equality><joint joint1=\"finger_l\" joint2=\"finger_r\" polycoef=\"0 1 0 0 0\" solref=\"0.005 1\"/></equality>\n<actuator>\n");
    for i in 0..6 {
        let _ = writeln!(
            out,
            r#"<position name="{n}" joint="{n}" kp="{}" kv="{}"/>"#,
            KP[i],
            KV[i],
            n = JOINT_NAMES[i]
        );
    }
    out.push_str(
        "<motor name=\"gripper\" joint=\"finger_r\" ctrlrange=\"-200 200\"/>\n</actuator>\n</mujoco>\n",
    );
    out
}
