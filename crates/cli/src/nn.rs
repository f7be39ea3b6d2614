//! `reset-il nn`: the neural-network foundation's commands — `fit-demo` (a tiny model trained
//! with every training utility, checkpointing and resuming; the crash tests drive it) and
//! `bench` (our transformer blocks against burn's stock encoder, one training step).

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use reset_nn::bench::{run_bench, BenchConfig};
use reset_nn::demo::{fit_demo, FitDemoConfig, FitDemoRun};
use reset_nn::DeviceSpec;

#[derive(Args)]
pub struct NnArgs {
    #[command(subcommand)]
    command: NnCommand,
}

#[derive(Subcommand)]
enum NnCommand {
    /// Train a tiny regression model on synthetic data, checkpointing every K steps
    /// (`--resume` continues from DIR/latest). Prints a JSON report on stdout.
    FitDemo {
        /// Total optimisation steps.
        #[arg(long, default_value_t = 40)]
        steps: u64,
        /// Output directory (metrics.jsonl, checkpoints, final weights, loss.png).
        #[arg(long)]
        out: PathBuf,
        /// Continue from the latest checkpoint in --out.
        #[arg(long)]
        resume: bool,
        /// Checkpoint every this many steps.
        #[arg(long, default_value_t = 5)]
        ckpt_every: u64,
        /// Seed of data, initialisation and batching.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Sleep this many milliseconds after every step (for kill tests).
        #[arg(long, default_value_t = 0)]
        sleep_ms: u64,
        /// Device: cpu, cuda, cuda:N.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
    /// Time one training step of a 4-layer pre-LN transformer (d 128, 4 heads, FF 512,
    /// seq 64, batch 32, AdamW): our blocks vs burn's stock TransformerEncoder.
    Bench {
        /// Print the JSON report on stdout (progress goes to stderr either way).
        #[arg(long)]
        json: bool,
        /// Timed steps (median reported).
        #[arg(long, default_value_t = 7)]
        steps: usize,
        /// Untimed warm-up steps.
        #[arg(long, default_value_t = 2)]
        warmup: usize,
        /// Device: cpu, cuda, cuda:N.
        #[arg(long, default_value = "cpu")]
        device: String,
    },
}

pub fn run(args: NnArgs) -> Result<()> {
    match args.command {
        NnCommand::FitDemo {
            steps,
            out,
            resume,
            ckpt_every,
            seed,
            sleep_ms,
            device,
        } => {
            let dev = device.parse::<DeviceSpec>()?.train_device()?;
            let cfg = FitDemoConfig::new(steps)
                .with_ckpt_every(ckpt_every)
                .with_seed(seed);
            let run = FitDemoRun {
                resume,
                sleep_per_step: Duration::from_millis(sleep_ms),
            };
            let report = fit_demo(&cfg, &out, &run, &dev)
                .with_context(|| format!("fit-demo in {}", out.display()))?;
            println!("{}", serde_json::to_string_pretty(&report)?);
        }
        NnCommand::Bench {
            json,
            steps,
            warmup,
            device,
        } => {
            let dev = device.parse::<DeviceSpec>()?.device()?;
            let cfg = BenchConfig {
                steps: steps.max(1),
                warmup,
                ..BenchConfig::default()
            };
            let r = run_bench(&cfg, &dev);
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                println!(
                    "ours {:.1} ms/step (fwd {:.1}, bwd {:.1}, opt {:.1})\nstock {:.1} ms/step (fwd {:.1}, bwd {:.1}, opt {:.1})\nspeedup {:.2}×",
                    r.ours_ms,
                    r.ours.forward_ms,
                    r.ours.backward_ms,
                    r.ours.optimizer_ms,
                    r.stock_ms,
                    r.stock.forward_ms,
                    r.stock.backward_ms,
                    r.stock.optimizer_ms,
                    r.speedup
                );
            }
        }
    }
    Ok(())
}
