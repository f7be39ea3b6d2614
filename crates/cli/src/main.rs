//! `reset-il`: the ReSET-in-Rust command-line program. Subcommands own one concern each; only
//! this binary uses `anyhow`, libraries return typed errors.

mod bench;
mod data;
mod dynamics;
mod encoder;
mod methods;
mod net_config;
mod nn;
mod policy;
mod recipes;
mod rectify_data;
mod serve;
mod sim;
mod track;
mod train;
mod train_all;
mod train_dp;

use anyhow::Result;
use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser)]
#[command(
    name = "reset-il",
    version,
    about = "ReSET: learning from humans to rearrange initial states (simulated benchmark)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The tabletop simulator: tasks, renders, rollouts, scripted agents, benchmarks, soak test.
    /// Without a subcommand, writes a demo of every task (renders and rollout GIFs).
    Sim(sim::SimArgs),
    /// Datasets: generate the three ReSET data sources, inspect, visualise.
    Data(data::DataArgs),
    /// Point tracks: evaluate trackers against simulator ground truth, benchmark them.
    Track(track::TrackArgs),
    /// Image encoders: train the default (a CNN on simulator frames), time the encoders.
    Encoder(encoder::EncoderArgs),
    /// Train the ReSET networks, the Diffusion Policy and the baselines.
    Train(train::TrainArgs),
    /// The paper's experiments in one command: data, training, evaluation, report.
    Bench(bench::BenchArgs),
    /// Evaluate a method on a task's scenarios (success with 95% Wilson intervals).
    Eval(policy::EvalArgs),
    /// Run one episode of a method and write its animation (flows, score over time).
    Rollout(policy::RolloutArgs),
    /// Policies: time one decision (`policy bench`).
    Policy(policy::PolicyArgs),
    /// Neural-network foundation: a checkpointed demo fit (resume, crash tests), the transformer
    /// training-step benchmark.
    Nn(nn::NnArgs),
}

/// Keep freed memory in the process instead of handing it back to the kernel at once.
///
/// Training allocates and frees the same few megabyte-sized tensors every step. With glibc's
/// defaults those above the (adaptive) mmap threshold are unmapped on free, and the top of the
/// heap is trimmed, so every step pays page faults and zeroing for fresh pages: 10–15% of a
/// Diffusion Policy training step here. A fixed 32 MiB threshold (glibc's maximum) and a 1 GiB
/// trim threshold keep those pages; peak memory is unchanged.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any thread starts.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

fn main() {
    tune_allocator();
    let cli = Cli::parse();
    // The command runs on a worker of its own rayon pool (RAYON_NUM_THREADS or one per core),
    // not on the main thread: a parallel operation started from outside a pool hands its work
    // to the pool and sleeps until it is done, and with the thousands of small parallel ops
    // of a training step those hand-overs (a futex wake each) were ~8% of a step on this VM.
    let result: Result<()> = match rayon::ThreadPoolBuilder::new()
        .stack_size(8 << 20)
        .thread_name(|i| format!("reset-il-{i}"))
        .build()
    {
        Ok(pool) => pool.install(|| run(cli.command)),
        Err(_) => run(cli.command),
    };
    if let Err(e) = result {
        eprintln!("error: {}", one_message(&e));
        std::process::exit(1);
    }
}

/// The error and its causes as one line, each cause once: the library errors name their cause
/// in their own message (`{path}: {source}`), which a plain `{:#}` would print a second time.
fn one_message(e: &anyhow::Error) -> String {
    let mut msg = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !msg.contains(&c) {
            msg.push_str(": ");
            msg.push_str(&c);
        }
    }
    msg
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Sim(args) => sim::run(args),
        Command::Data(args) => data::run(args),
        Command::Track(args) => track::run(args),
        Command::Encoder(args) => encoder::run(args),
        Command::Train(args) => train::run(args),
        Command::Nn(args) => nn::run(args),
        Command::Bench(args) => bench::run(args),
        Command::Eval(args) => policy::run_eval(args),
        Command::Rollout(args) => policy::run_rollout(args),
        Command::Policy(args) => policy::run_policy_command(args),
    }
}

/// A progress bar on stderr (stdout stays clean for `--json`).
pub fn progress_bar(len: u64, msg: impl Into<String>) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>32} [{bar:30}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(msg.into());
    pb
}

/// Write `frames` as a GIF animation (`.gif`) or an 8-frame contact sheet (`.png`), by the
/// extension of `out`.
pub fn save_animation_or_sheet(
    out: &std::path::Path,
    frames: &[reset_render::Frame],
    fps: f32,
) -> anyhow::Result<()> {
    use reset_render::{contact_sheet, save_gif, save_png, spread_indices, GifFrames};
    match out.extension().and_then(|e| e.to_str()) {
        Some("gif") => save_gif(out, &GifFrames { frames, fps })?,
        Some("png") => {
            let picks: Vec<_> = spread_indices(frames.len(), 8)
                .into_iter()
                .map(|k| frames[k].clone())
                .collect();
            let Some(sheet) = contact_sheet(&picks, 4) else {
                anyhow::bail!("--out {}: no frames to draw", out.display())
            };
            save_png(out, &sheet)?
        }
        _ => anyhow::bail!(
            "--out {}: use a .png (contact sheet) or .gif (animation) file name",
            out.display()
        ),
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::one_message;

    #[test]
    fn a_cause_already_in_the_message_is_not_repeated() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "dataset directory not found");
        let e = anyhow::Error::new(reset_dataset::DatasetError::Io {
            path: "/x".into(),
            source: io,
        });
        assert_eq!(one_message(&e), "/x: dataset directory not found");
        // A context whose cause it does not name gets the cause appended.
        let e = anyhow::anyhow!("disk full").context("writing /y");
        assert_eq!(one_message(&e), "writing /y: disk full");
    }
}
