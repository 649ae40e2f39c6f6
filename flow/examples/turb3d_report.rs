//! The TURB3D record of a data directory, generated first if it is missing
//! (the same code and file as `rlflow-cli flow generate turb3d`), and the
//! tables of docs/turb3d.md from its header: the statistics averaged over the
//! frames, their range, the spectrum and the interpolation error at the
//! exact probes.
//! `cargo run --release -p rlflow-flow --example turb3d_report -- DATA_DIR`

use std::path::PathBuf;

use rlflow_flow::flow::turb3d::{self, Turb3dRecordConfig};

fn main() {
    let dir = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(rlflow_flow::flow::turb::default_data_dir);
    let flow = turb3d::ensure_record_with(&dir, &Turb3dRecordConfig::default(), &mut |p| {
        if let Some(line) = p.line {
            eprintln!("{line}");
        }
    })
    .expect("TURB3D record");
    let s = flow.stats();
    println!("{}", serde_json::to_string(&s).unwrap());
    let h = flow.header();
    let range = |f: &dyn Fn(&rlflow_dns::dns3d::Diagnostics3d) -> f64| {
        let v: Vec<f64> = h.frame_stats.iter().map(f).collect();
        (v.iter().cloned().fold(f64::INFINITY, f64::min), v.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
    };
    let (lo, hi) = range(&|d| d.re_lambda);
    println!("Re_λ over the frames: {lo:.1} … {hi:.1}");
    let (lo, hi) = range(&|d| d.energy);
    println!("E over the frames: {lo:.3} … {hi:.3}");
    let (lo, hi) = range(&|d| d.dissipation);
    println!("ε over the frames: {lo:.4} … {hi:.4}");
    let inj: f64 = h.frame_stats.iter().map(|d| d.injection).sum::<f64>() / h.frame_stats.len() as f64;
    println!("mean injection {inj:.4}, mean dissipation {:.4}", s.dissipation);
    println!("\n| k | kη | ε^(-2/3) k^(5/3) E(k) |\n|---|---|---|");
    for (k, e) in h.spectrum.iter().enumerate().skip(1) {
        let k = k as f64;
        println!("| {k} | {:.2} | {:.2} |", k * s.eta, s.dissipation.powf(-2.0 / 3.0) * k.powf(5.0 / 3.0) * e);
    }
    println!("\nsha256 {} ({} solver steps)", flow.sha256(), h.solver_steps);
}
