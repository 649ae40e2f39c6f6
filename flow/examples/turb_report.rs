//! Markdown tables for docs/turb.md from a TURB dataset's header: energy and
//! enstrophy during the spin-up and the record, the energy spectrum, the
//! statistics and the interpolation error at the exact probes.
//! `cargo run --release -p rlflow-flow --example turb_report -- DATA_DIR`

use std::path::PathBuf;

use rlflow_flow::flow::turb::{self, TurbFlow};

fn main() {
    let dir = std::env::args().nth(1).map(PathBuf::from).unwrap_or_else(turb::default_data_dir);
    let flow = TurbFlow::open(&turb::dataset_path(&dir)).expect("dataset");
    let h = flow.header();
    let s = flow.stats();
    println!("| statistic | value | target |\n|---|---|---|");
    println!("| u_rms | {:.3} | 3.78 ± 5% |", s.u_rms);
    println!("| ω_rms | {:.3} | |", s.omega_rms);
    println!("| τ_ω = 1/ω_rms | {:.4} | 0.11 ± 15% |", s.tau_omega);
    println!("| ω_rms / u_rms | {:.3} | 2.40 |", s.omega_rms / s.u_rms);
    let (e_mean, z_mean) = (0.5 * s.u_rms * s.u_rms, 0.5 * s.omega_rms * s.omega_rms);
    // Per-frame spread: how unsteady the large scales are.
    let sd = |v: &[f64]| {
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    };
    println!("| frame-to-frame std of u_rms | {:.3} | |", sd(&h.frame_u_rms));
    // Halves of the record: stationarity.
    let half = h.frames / 2;
    let rms = |v: &[f64]| (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt();
    println!(
        "| u_rms, first / second half | {:.3} / {:.3} | |",
        rms(&h.frame_u_rms[..half]),
        rms(&h.frame_u_rms[half..])
    );
    println!(
        "| interpolation rms rel. error at {} probes: u, ∇u | {:.2e}, {:.2e} | ∇u ≤ 1% |",
        s.probes, s.interp_rel_err_u, s.interp_rel_err_grad
    );
    println!("\nSpin-up (E = ½<|u|²>, Z = ½<ω²>):\n\n| t | E | Z |\n|---|---|---|");
    for d in h.spinup.iter().step_by(5) {
        println!("| {:.1} | {:.3} | {:.2} |", d.time, d.energy, d.enstrophy);
    }
    println!("\nRecord, every 2.5 time units (frame k at t = k·{}):\n\n| t | E | Z |\n|---|---|---|", h.frame_dt);
    for k in (0..h.frames).step_by(250) {
        let (u, w) = (h.frame_u_rms[k], h.frame_omega_rms[k]);
        println!("| {:.1} | {:.3} | {:.2} |", k as f64 * h.frame_dt, 0.5 * u * u, 0.5 * w * w);
    }
    println!("\nmean E = {e_mean:.3}, mean Z = {z_mean:.2}");
    println!("\nTime-averaged energy spectrum (unit shells), with the local slope d ln E / d ln k:\n");
    println!("| k | E(k) | slope |\n|---|---|---|");
    let sp = &h.spectrum;
    for k in [1usize, 2, 3, 4, 5, 6, 8, 10, 12, 16, 20, 24, 32, 40, 48, 56, 64, 72, 80, 85] {
        if k + 1 >= sp.len() {
            break;
        }
        let slope = ((sp[k + 1] / sp[k - 1]).ln()) / (((k + 1) as f64) / ((k - 1).max(1) as f64)).ln();
        println!("| {k} | {:.3e} | {:.2} |", sp[k], if k > 1 { slope } else { f64::NAN });
    }
    println!("\nsolver steps {}, {} frames of {}², sha256 {}", h.solver_steps, h.frames, h.grid, flow.sha256());
}
