//! `s2s-hil-sim` binary.
fn main() -> anyhow::Result<()> {
    anyhow::bail!("s2s-hil-sim: the simulator is not built yet (issue 4)")
}
