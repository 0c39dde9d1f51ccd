//! bench-tracker: accuracy and cost of each tracker on rendered frames with known truth, and the renderer's
//! own cost. Writes `DIR/tracker.json`.
//!
//! The sequence moves everything at once: the target slides and rotates on the screen, the camera
//! translates, turns and rolls (with a 3 Hz tremor that blurs the exposure), and a soft shadow sweeps across
//! the target. A further set of frames shows the same scenes without the target (false positives).

mod cost;
mod measure;
mod scenario;
mod score;

use anyhow::{Context, Result};
use clap::Parser;
use serde_json::json;
use std::path::PathBuf;

#[derive(Parser)]
#[command(about = "Tracker accuracy and cost on rendered frames; writes DIR/tracker.json")]
struct Args {
    #[arg(long, default_value = "runs/bench")]
    out: PathBuf,
    #[command(flatten)]
    sequence: measure::Sequence,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut results = Vec::new();
    let mut renderer = Vec::new();
    for (w, h) in [(320, 240), (640, 480)] {
        let size = measure::size(&args.sequence, w, h)?;
        results.extend(size.results);
        renderer.push(size.renderer);
    }
    let report = json!({ "results": results, "renderer": renderer });
    println!("{}", serde_json::to_string_pretty(&report)?);
    std::fs::create_dir_all(&args.out).with_context(|| format!("create {}", args.out.display()))?;
    let path = args.out.join("tracker.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("write {}", path.display()))?;
    eprintln!("bench-tracker: wrote {}", path.display());
    Ok(())
}
