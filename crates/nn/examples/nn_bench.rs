//! The transformer training-step benchmark without the CLI (a quicker release build):
//! `cargo run --release -p reset-nn --example nn_bench [steps]`. JSON on stdout.

fn main() {
    let steps = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    let cfg = reset_nn::bench::BenchConfig {
        steps,
        ..Default::default()
    };
    let r = reset_nn::bench::run_bench(&cfg, &burn::tensor::Device::flex());
    match serde_json::to_string_pretty(&r) {
        Ok(s) => println!("{s}"),
        Err(e) => eprintln!("error: {e}"),
    }
}
