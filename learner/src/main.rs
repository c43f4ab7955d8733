//! `s2s-learner`: the learner's one binary (its command line:
//! [`s2s_learner::cli`]).
use clap::Parser;
use s2s_learner::cli::{self, Cli};

fn main() -> anyhow::Result<()> {
    let refused = s2s_learner::support::heap::tune_for_tensors();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    if !refused.is_empty() {
        tracing::debug!(
            ?refused,
            "the allocator refused these settings (see heap.rs)"
        );
    }
    let cli = Cli::parse();
    tch::set_num_threads(cli.threads);
    cli::run(cli)
}
