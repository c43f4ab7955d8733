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
