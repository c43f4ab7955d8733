//! `s2s-controller` binary.
fn main() -> anyhow::Result<()> {
    anyhow::bail!("s2s-controller: the control loop is not built yet (issue 5)")
}
