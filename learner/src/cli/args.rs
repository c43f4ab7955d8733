//! Command-line value parsers and arguments shared by the learner's subcommands.

/// Parses `x,y,z` (metres) for the workspace-box flags; negative values allowed.
pub fn parse_xyz(s: &str) -> Result<[f64; 3], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(format!(
            "expected x,y,z (3 comma-separated numbers), got {s:?}"
        ));
    }
    let mut v = [0.0; 3];
    for (out, p) in v.iter_mut().zip(&parts) {
        *out = p
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| format!("{p:?} in {s:?} is not a finite number"))?;
    }
    Ok(v)
}

/// The sampling options `generate` and the pad share.
#[derive(Debug, Clone, clap::Args)]
pub struct SamplingArgs {
    /// Trajectories per sketch pair.
    #[arg(long, default_value_t = 3)]
    pub m: i64,
    /// Latent noise scale (in units of the posterior σ).
    #[arg(long, default_value_t = 1.0)]
    pub noise: f64,
    /// Make trajectory 0 the noise-free mean.
    #[arg(long)]
    pub include_mean: bool,
}

// ---------------------------------------------------------------- value enums

// The command-line names of the domain's enums (the same names, the same
// help), so that clap stays in this layer.

/// The shape family of random training trajectories.
/// (`Family` on the command line.)
// The variants' docs are the help text, links as the domain enum has them.
#[allow(rustdoc::broken_intra_doc_links)]
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FamilyArg {
    /// Free-space curves anywhere in the box ([`random_trajectory`]).
    Free,
    /// Task-shaped paths ([`reach_trajectory`]): from near the home pose down
    /// onto one or two low targets, each approached from above.
    Reach,
    /// One free curve in four, the rest task-shaped.
    Mixed,
}

impl From<FamilyArg> for crate::generator::traj::Family {
    fn from(a: FamilyArg) -> Self {
        match a {
            FamilyArg::Free => Self::Free,
            FamilyArg::Reach => Self::Reach,
            FamilyArg::Mixed => Self::Mixed,
        }
    }
}

/// How the gripper moves during a demo.
/// (`GripperRule` on the command line.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GripperRuleArg {
    /// The opening `--gripper` throughout.
    Hold,
    /// Open; closed from the path's first low point; open at the end.
    PickPlace,
}

impl From<GripperRuleArg> for crate::formats::demo::GripperRule {
    fn from(a: GripperRuleArg) -> Self {
        match a {
            GripperRuleArg::Hold => Self::Hold,
            GripperRuleArg::PickPlace => Self::PickPlace,
        }
    }
}

/// Which agent a run uses (`rl run --agent`).
/// (`AgentKind` on the command line.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AgentKindArg {
    /// IBRL: the RL actor and π_IL, chosen between by the target critic.
    Ibrl,
    /// TD3 alone: π_IL acts only during the warm-up.
    Td3,
    /// π_IL alone (+ noise), no updates.
    Bc,
}

impl From<AgentKindArg> for crate::rl::agent::AgentKind {
    fn from(a: AgentKindArg) -> Self {
        match a {
            AgentKindArg::Ibrl => Self::Ibrl,
            AgentKindArg::Td3 => Self::Td3,
            AgentKindArg::Bc => Self::Bc,
        }
    }
}

/// How acting waits for updates.
/// (`Pace` on the command line.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PaceArg {
    /// The action at env step t uses every update requested up to t − U
    /// (waits for it): reproducible; for lockstep simulators.
    Lockstep,
    /// The actor never waits for an update (the real robot, real-time simulators).
    Realtime,
    /// The update requested at env step t finishes before the action at
    /// t + 1 is answered: the inline loop (update between the action and
    /// the next observation) on the learner thread. A baseline for the
    /// benchmarks, not for the robot.
    Inline,
}

impl From<PaceArg> for crate::rl::session::Pace {
    fn from(a: PaceArg) -> Self {
        match a {
            PaceArg::Lockstep => Self::Lockstep,
            PaceArg::Realtime => Self::Realtime,
            PaceArg::Inline => Self::Inline,
        }
    }
}

/// How the IL and RL proposals are chosen between.
/// (`SelectMode` on the command line.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SelectModeArg {
    /// argmax over the two target-critic values (`ibrl`).
    #[value(name = "ibrl")]
    Ibrl,
    /// sample from softmax(β·Q) (`ibrl_soft`).
    #[value(name = "ibrl_soft")]
    IbrlSoft,
}

impl From<SelectModeArg> for crate::rl::ibrl::SelectMode {
    fn from(a: SelectModeArg) -> Self {
        match a {
            SelectModeArg::Ibrl => Self::Ibrl,
            SelectModeArg::IbrlSoft => Self::IbrlSoft,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::parse_xyz;

    #[test]
    fn box_flags_take_negative_values_and_refuse_bad_ones() {
        assert_eq!(parse_xyz("-0.42,-0.2,0.02"), Ok([-0.42, -0.2, 0.02]));
        assert!(parse_xyz("1,2").is_err());
        assert!(parse_xyz("1,nan,2").is_err());
        assert!(parse_xyz("1,x,2").is_err());
    }
}
